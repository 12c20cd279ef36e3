"""Why a stage run is not in the store: how its key differs from the closest earlier build of the stage.

A run's version is the hash of its key (`RunKey`: code, params, inputs, extra key). On a cache miss the
store compares the key with those of the stage's earlier builds and names the differences from the one
that differs in the fewest parts (the newest among equals), in one line: ``since 0f0f1a2b3c4d5e6f: code
changed (stages/track/stage.py)``, ``since ...: params changed (optim.lr), inputs changed``, or ``no
earlier build``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from schemas.manifest import Manifest

NAMES_SHOWN = 3
"""Changed modules or params named in a cause; more are counted (``+2 more``)."""
_ABSENT = object()


@dataclass(frozen=True)
class RunKey:
    """What a stage run's version is the hash of, besides the stage name."""

    code_version: str
    code_modules: Mapping[str, str]
    """{source file: digest} (stages.core.code_identity); empty for a fixed label or an older manifest."""
    params: dict[str, Any]
    """Canonical params (schemas.manifest.canonical_params)."""
    inputs: tuple[str, ...]
    """Input versions, sorted."""
    extra_key: str | None

    @classmethod
    def of(cls, manifest: Manifest) -> RunKey:
        """The key an artifact was built with, from its manifest."""
        return cls(manifest.code_version, manifest.code_modules, manifest.params,
                   tuple(sorted(manifest.inputs)), manifest.extra_key)


def miss_cause(key: RunKey, earlier: Sequence[Manifest]) -> str:
    """Why the run of ``key`` is not among ``earlier`` (manifests of the same stage), in one line."""
    if not earlier:
        return "no earlier build"
    newest_first = sorted(earlier, key=lambda manifest: manifest.created, reverse=True)
    found = [(changes(RunKey.of(manifest), key), manifest.version) for manifest in newest_first]
    diff, version = min(found, key=lambda pair: len(pair[0]))
    return f"since {version}: {', '.join(diff) or 'same key under an older version formula'}"


def changes(before: RunKey, now: RunKey) -> list[str]:
    """The parts of ``now`` that differ from ``before``, each as a short phrase naming what changed."""
    found = []
    if before.code_version != now.code_version:
        found.append(f"code changed ({_code_names(before.code_modules, now.code_modules)})")
    if before.params != now.params:
        found.append(f"params changed ({_shown(changed_params(before.params, now.params))})")
    if before.inputs != now.inputs:
        found.append("inputs changed")
    if before.extra_key != now.extra_key:
        found.append("extra key changed")
    return found


def changed_params(before: Any, now: Any, prefix: str = "") -> list[str]:
    """Dotted names of the leaves that differ between two canonical params (added and removed ones too)."""
    if isinstance(before, dict) and isinstance(now, dict):
        return [name for key in sorted(before.keys() | now.keys()) for name in
                changed_params(before.get(key, _ABSENT), now.get(key, _ABSENT), f"{prefix}{key}.")]
    return [] if before == now else [prefix.rstrip(".") or "params"]


def _code_names(before: Mapping[str, str], now: Mapping[str, str]) -> str:
    """The source files whose digests differ (added and removed ones too), or why none can be named."""
    if not before or not now:
        return "the earlier build names no modules" if not before else "this run names no modules"
    changed = sorted(path for path in before.keys() | now.keys() if before.get(path) != now.get(path))
    return _shown(changed) if changed else "same module digests"


def _shown(names: list[str]) -> str:
    """The first `NAMES_SHOWN` of ``names``, and how many more there are."""
    more = len(names) - NAMES_SHOWN
    return ", ".join(names[:NAMES_SHOWN]) + (f", +{more} more" if more > 0 else "")
