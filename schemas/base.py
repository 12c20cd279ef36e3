"""Schema plumbing shared by every table: names, versions, validation.

Every spf2 table schema carries ``spf2.schema`` (its name) and ``spf2.schema_version`` in its Arrow
metadata. Writers validate a table against the registered schema of that name and version; readers
refuse a name or version they do not know, with an error that names the file.
"""

from __future__ import annotations

import pyarrow as pa

from schemas.errors import InputError

NAME_KEY = b"spf2.schema"
VERSION_KEY = b"spf2.schema_version"

_KNOWN_VERSIONS: dict[str, set[str]] = {}


def make_schema(
    name: str, version: int, fields: list[pa.Field], extra_meta: dict[bytes, bytes] | None = None
) -> pa.Schema:
    """Build a named, versioned schema and register its version as readable."""
    _KNOWN_VERSIONS.setdefault(name, set()).add(str(version))
    meta = {NAME_KEY: name.encode(), VERSION_KEY: str(version).encode(), **(extra_meta or {})}
    return pa.schema(fields, metadata=meta)


def schema_name(schema: pa.Schema) -> str | None:
    meta = schema.metadata or {}
    return meta[NAME_KEY].decode() if NAME_KEY in meta else None


def check_schema(schema: pa.Schema, source: str = "<table>") -> None:
    """Raise InputError when ``schema`` claims an spf2 schema name/version this code cannot read."""
    meta = schema.metadata or {}
    if NAME_KEY not in meta:
        return
    name = meta[NAME_KEY].decode()
    version = meta.get(VERSION_KEY, b"?").decode()
    if name not in _KNOWN_VERSIONS:
        raise InputError(f"{source}: unknown table schema {name!r}")
    if version not in _KNOWN_VERSIONS[name]:
        known = ", ".join(sorted(_KNOWN_VERSIONS[name]))
        raise InputError(f"{source}: schema {name!r} version {version} is unknown to this code (knows {known})")


def validate_table(table: pa.Table, expected: pa.Schema | None = None) -> None:
    """Check a table against ``expected`` (or its own declared schema): names, types, nulls.

    Raises InputError naming the first offending field.
    """
    schema = expected if expected is not None else table.schema
    check_schema(schema)
    if table.schema.names != schema.names:
        raise InputError(f"table fields {table.schema.names} differ from schema fields {schema.names}")
    for field in schema:
        column = table.column(field.name)
        if column.type != field.type:
            raise InputError(f"field {field.name!r}: type {column.type} where the schema says {field.type}")
        if not field.nullable and column.null_count:
            raise InputError(f"field {field.name!r}: {column.null_count} null values in a non-nullable field")
