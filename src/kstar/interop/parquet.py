"""LeRobot frame tables in Parquet, typed as Hugging Face ``datasets`` types them.

A feature of shape ``[1]`` is a plain column, ``[n]`` a fixed-size list (``datasets.List(length=n)``),
``[h, w]`` a list of lists (``datasets.Array2D``); the file's ``huggingface`` schema metadata names those
types, as ``datasets`` writes it, so LeRobot's loader reads the columns back with their shapes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kstar.exceptions import DatasetError

_ARROW = {"float16": "float16", "float32": "float32", "float64": "float64", "int64": "int64", "bool": "bool_",
          "int32": "int32", "uint8": "uint8"}  # fmt: skip


def _pa():
    import pyarrow as pa

    return pa


def _column(values: np.ndarray, feature: dict):
    pa = _pa()
    shape, dtype = list(feature["shape"]), feature["dtype"]
    arrow = getattr(pa, _ARROW[dtype])()
    v = np.ascontiguousarray(values, dtype=np.dtype("bool" if dtype == "bool" else dtype))
    if shape == [1]:
        return pa.array(v.reshape(-1), type=arrow)
    if len(shape) == 1:
        return pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1), type=arrow), shape[0])
    if len(shape) == 2:
        n, h, w = len(v), shape[0], shape[1]
        inner = pa.ListArray.from_arrays(pa.array(np.arange(0, n * h * w + 1, w, dtype=np.int32)),
                                         pa.array(v.reshape(-1), type=arrow))  # fmt: skip
        return pa.ListArray.from_arrays(pa.array(np.arange(0, n * h + 1, h, dtype=np.int32)), inner)
    raise DatasetError(f"a feature of shape {shape} cannot be written to Parquet here")


def _hf_type(feature: dict) -> dict:
    shape, dtype = list(feature["shape"]), feature["dtype"]
    if shape == [1]:
        return {"dtype": dtype, "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": dtype, "_type": "Value"}, "length": shape[0], "_type": "List"}
    return {"shape": shape, "dtype": dtype, "_type": "Array2D"}


def write_table(path: str | Path, columns: dict[str, np.ndarray], features: dict[str, dict]) -> None:
    """Write ``columns`` (feature -> ``[N, *shape]``) to ``path`` in the order of ``features``."""
    pa = _pa()
    import pyarrow.parquet as pq

    keys = [k for k in features if k in columns]
    table = pa.table({k: _column(columns[k], features[k]) for k in keys})
    hf = {"info": {"features": {k: _hf_type(features[k]) for k in keys}}}
    table = table.replace_schema_metadata({"huggingface": json.dumps(hf)})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="zstd")


def read_table(path: str | Path, features: dict[str, dict]) -> dict[str, np.ndarray]:
    """The columns of ``path`` that ``features`` declares, as arrays ``[N, *shape]`` of their dtype."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: the data file is missing")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - truncated or not Parquet
        raise DatasetError(f"{path}: the data file is unreadable ({type(exc).__name__})") from None
    out = {}
    for key, feature in features.items():
        if key not in table.column_names or feature["dtype"] in ("video", "image", "string"):
            continue
        col = table.column(key).combine_chunks()
        shape = [int(s) for s in feature["shape"]]
        while _is_list(col):
            col = col.flatten()
        values = col.to_numpy(zero_copy_only=False)
        try:
            out[key] = values.reshape(-1, *shape) if shape != [1] else values.reshape(-1)
        except ValueError:
            raise DatasetError(
                f"{path}: column {key!r} does not have the shape {shape} that meta/info.json gives"
            ) from None
    return out


def _is_list(col) -> bool:
    pa = _pa()
    return pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type)
