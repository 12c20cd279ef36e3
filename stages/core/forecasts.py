"""The reader of a forecast artifact (stage ``forecast``): its shards of the forecasts table
(schemas.forecasts; SPFNet's forecast stage and the baselines write them), its ForecastsMeta, and its
rows as arrays.

Outside the writers, this is the one module that names the shards' files. The range-map spec is the
meta's, read once per artifact: the writers give each shard's schema the same spec (the dataset's),
so no shard's Arrow metadata is parsed again.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from schemas.forecasts import decode_forecasts, shard_names
from schemas.meta import ForecastsMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.store import Artifact, ArtifactStore, TypedArtifact

KEY_COLUMNS = ("sequence", "origin_frame", "step", "frame")
"""The columns that name a forecast scan: sequence, origin frame t0, step k, frame t0 + k."""


@dataclass(frozen=True)
class ForecastsView(TypedArtifact[ForecastsMeta]):
    """A forecast artifact, its typed metadata and its shard files (in shard order)."""

    shards: list[str]

    @property
    def spec(self) -> RangeMapSpec:
        """The range-map spec of every forecast range map of the artifact."""
        return self.meta.range_spec

    def table(self, shard: str, columns: Sequence[str] | None = None, filters: Any = None) -> pa.Table:
        """Rows of one shard in stored order, ``columns`` of them (None: all), ``filters`` as pyarrow takes them."""
        return self.artifact.read_table(shard, columns=None if columns is None else list(columns), filters=filters)

    def arrays(self, shard: str, filters: Any = None) -> dict[str, np.ndarray]:
        """Rows of one shard decoded (schemas.forecasts.decode_forecasts): range/mask (R, H, W) on the meta's grid."""
        return decode_forecasts(self.table(shard, filters=filters), self.spec)

    def keys(self, columns: Sequence[str] = KEY_COLUMNS) -> list[tuple[Any, ...]]:
        """The ``columns`` of every row as tuples, shard by shard in stored order (only those columns are read)."""
        out: list[tuple[Any, ...]] = []
        for shard in self.shards:
            table = self.table(shard, columns=columns)
            out += zip(*(table.column(c).to_pylist() for c in columns), strict=True)
        return out


def forecasts_view(artifact: Artifact) -> ForecastsView:
    """The ForecastsView of a forecast artifact; ArtifactError when it is another stage's."""
    return ForecastsView(artifact, artifact.read_meta(ForecastsMeta), shard_names(artifact.files))


def load_forecasts(store: ArtifactStore, ref: str) -> ForecastsView:
    """Resolve a forecast artifact (version, prefix or alias) to its ForecastsView."""
    return forecasts_view(store.get(ref))
