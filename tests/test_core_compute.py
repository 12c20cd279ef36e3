"""The shared Dask loop and the Dask settings of data-parallel stages."""

from __future__ import annotations

import pytest

from schemas.manifest import canonical_params
from stages.core.compute import DaskParams, each_result


class Squares(DaskParams):
    """A data-parallel stage's parameters: one field of its own, the Dask settings inherited."""

    power: int = 2


def power(item: int) -> int:
    if item < 0:
        raise ValueError(f"negative item {item}")
    return item**2


def test_each_result_pairs_every_result_with_its_item_and_raises_a_task_error():
    params = Squares(workers=1, processes=False)
    with params.dask_client() as client:
        results = dict(each_result(client, power, [3, 1, 2, 5], "squares", unit="item"))
        assert results == {0: 9, 1: 1, 2: 4, 3: 25}
        assert list(each_result(client, power, [], "nothing")) == []
        with pytest.raises(ValueError, match="negative item -4"):
            list(each_result(client, power, [1, -4], "squares"))


def test_the_dask_settings_are_not_part_of_the_version():
    here = Squares(workers=1, processes=False)
    there = Squares(dask_address="tcp://scheduler:8786", workers=8)
    assert canonical_params(here) == canonical_params(there) == {"power": 2}
    assert (here.workers, here.processes, there.dask_address) == (1, False, "tcp://scheduler:8786")


def _malloc_env() -> dict[str, str | None]:
    import os

    return {name: os.environ.get(name) for name in ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS")}


def test_local_worker_processes_keep_glibc_malloc_defaults_and_one_openmp_thread():
    """Dask's MALLOC_TRIM_THRESHOLD_ makes every large array a fresh mmap (a 40-frame ingest 25% slower)."""
    from stages.core.compute import dask_client

    with dask_client(n_workers=1) as client:
        (env,) = client.run(_malloc_env).values()
    assert env == {"MALLOC_TRIM_THRESHOLD_": None, "OMP_NUM_THREADS": "1"}
