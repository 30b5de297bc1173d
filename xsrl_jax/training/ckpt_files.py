"""What :mod:`xsrl_jax.training.checkpoint` writes beside the arrays: leaf specs of the manifest (shape, dtype, kind)
and their compatibility, exact JSON comparison, and the file utilities of an atomic save (hashes, listings, fsync)."""

from __future__ import annotations

import hashlib
import json
import math
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

PY_SCALARS = (bool, int, float, complex)


# ----------------------------------------------------------------------------- leaf specs


def is_key_array(x) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def is_empty(x) -> bool:
    return not isinstance(x, PY_SCALARS) and math.prod(getattr(x, "shape", ())) == 0


def leaf_spec(path: str, x) -> dict:
    if isinstance(x, PY_SCALARS):
        return {"path": path, "kind": "py", "shape": [], "dtype": type(x).__name__}
    if isinstance(x, jax.Array):
        return {"path": path, "kind": "jax", "shape": list(x.shape), "dtype": str(x.dtype)}
    if isinstance(x, (np.ndarray, np.generic)):
        return {"path": path, "kind": "np", "shape": list(np.shape(x)), "dtype": str(np.asarray(x).dtype)}
    raise TypeError(f"unsupported leaf type {type(x).__name__} at {path or '<root>'}")


def flatten(tree) -> tuple[list[str], list[Any], Any]:
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(tree)
    paths = [jax.tree_util.keystr(p) for p, _ in leaves_with_path]
    return paths, [x for _, x in leaves_with_path], treedef


def fmt(spec: dict) -> str:
    if spec["kind"] == "py":
        return f"python {spec['dtype']}"
    return f"shape {tuple(spec['shape'])} dtype {spec['dtype']}"


def scalar_kind_ok(py_type: str, dtype: str) -> bool:
    """A python scalar leaf is compatible with a 0-d array of the same kind (jit turns ints into arrays)."""
    try:
        dt = jnp.dtype(dtype)  # "key<fry>" etc. are not numpy dtypes
    except TypeError:
        return False
    if py_type == "bool":
        return dt == np.bool_
    if py_type == "int":
        return jax.dtypes.issubdtype(dt, np.integer)
    if py_type == "float":
        return jax.dtypes.issubdtype(dt, np.floating)
    if py_type == "complex":
        return jax.dtypes.issubdtype(dt, np.complexfloating)
    return False


def compatible(saved: dict, want: dict) -> bool:
    if saved["kind"] == "py" and want["kind"] == "py":
        return saved["dtype"] == want["dtype"]
    if saved["kind"] == "py":
        return want["shape"] == [] and scalar_kind_ok(saved["dtype"], want["dtype"])
    if want["kind"] == "py":
        return saved["shape"] == [] and scalar_kind_ok(want["dtype"], saved["dtype"])
    return saved["shape"] == want["shape"] and saved["dtype"] == want["dtype"]


# ----------------------------------------------------------------------------- meta / files


def json_exact(a, b) -> bool:
    """Strict structural equality that also checks JSON types (and treats NaN == NaN)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(json_exact(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(json_exact(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


def sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def list_files(root: str) -> list[str]:
    out = []
    for dirpath, _, files in os.walk(root):
        for name in files:
            out.append(os.path.relpath(os.path.join(dirpath, name), root).replace(os.sep, "/"))
    return sorted(out)


def write_json_synced(path: str, obj) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())


def fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: exists, owned by someone else
        return True
    return True
