"""Orbax checkpoints of arbitrary JAX pytrees plus a small JSON metadata dict.

Layout of ``directory``::

    <step>/                      committed checkpoint (published by one atomic rename)
        state/                   an Orbax StandardCheckpointHandler checkpoint of the pytree
        meta.json                the user metadata dict
        manifest.json            written last: leaf specs + size/sha256 of every file above
    .tmp-<step>-<pid>-<hex>/     a save in progress (or killed mid-way): ignored; removed by a later save
                                 once process <pid> is gone

A step directory counts as committed only if it is named by digits and holds
``manifest.json``. Because the whole step directory is built under a temporary
name and renamed into place only once complete, a run killed during ``save``
leaves the previous checkpoints untouched. ``restore`` re-hashes every file
listed in the manifest, so truncated / garbled / deleted files are reported as
corruption (Orbax/TensorStore alone do not detect a garbled data chunk: it is
restored silently with wrong values).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from xsrl_jax.errors import CheckpointError
from xsrl_jax.training import ckpt_files as cf
from xsrl_jax.training.critical import critical

__all__ = ["CheckpointError", "Checkpointer"]

_FORMAT = "xsrl_jax.checkpoint/1"
_MANIFEST = "manifest.json"
_META = "meta.json"
_STATE = "state"
_TMP_PREFIX = ".tmp-"
_TRASH_PREFIX = ".trash-"
_STEP_RE = re.compile(r"^\d+$")


# ----------------------------------------------------------------------------- checkpointer
def template(fn, *args):
    """Zeros shaped as ``fn(*args)``'s output, found by tracing, without compiling or running it: a restore target
    for :meth:`Checkpointer.restore` (e.g. ``template(lambda k: init_carry(env, cfg, spec, k), PRNGKey(0))``)."""
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(fn, *args))


def _uncommitted(x: jax.Array) -> jax.Array:
    """``x`` on the default device, not committed to it (typed PRNG keys stay keys)."""
    if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(np.asarray(jax.random.key_data(x)), impl=jax.random.key_impl(x))
    return jax.device_put(np.asarray(x))


class Checkpointer:
    """Synchronous, atomic Orbax checkpoints of a pytree + JSON meta, keeping the ``max_to_keep`` latest steps."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int | None = 3):
        if max_to_keep is not None and max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1 or None, got {max_to_keep}")
        self.directory = os.path.abspath(os.fspath(directory))
        self.max_to_keep = max_to_keep
        self._ckptr = None  # created lazily: importing/constructing orbax costs a little

    # -- orbax
    def _orbax(self):
        if self._ckptr is None:
            import orbax.checkpoint as ocp

            self._ckptr = ocp.Checkpointer(ocp.StandardCheckpointHandler())
        return self._ckptr

    def _err(self, step, reason: str) -> CheckpointError:
        where = f"step {step} in {self.directory}" if step is not None else self.directory
        return CheckpointError(f"checkpoint {where}: {reason}")

    # -- listing
    def _step_dir(self, step: int) -> str:
        return os.path.join(self.directory, str(int(step)))

    def all_steps(self) -> list[int]:
        """Committed steps, ascending. Temporary / partial directories (no manifest) are ignored."""
        try:
            names = os.listdir(self.directory)
        except FileNotFoundError:
            return []
        except OSError as e:
            raise CheckpointError(f"cannot list checkpoint directory {self.directory}: {e}") from e
        steps = [
            int(n) for n in names if _STEP_RE.match(n) and os.path.isfile(os.path.join(self.directory, n, _MANIFEST))
        ]
        return sorted(steps)

    def latest_step(self) -> int | None:
        steps = self.all_steps()
        return steps[-1] if steps else None

    def _remove_leftovers(self) -> None:
        """Remove temporary/trash directories left by saves that were killed part-way.

        Only directories of this process or of processes that no longer exist are removed, so a reader or a second
        writer on the same host is never disturbed (the pid is part of the name).
        """
        try:
            names = os.listdir(self.directory)
        except OSError:
            return
        for n in names:
            m = re.match(r"^\.(?:tmp|trash)-\d+-(\d+)-[0-9a-f]+$", n)
            if m and (int(m.group(1)) == os.getpid() or not cf.pid_alive(int(m.group(1)))):
                shutil.rmtree(os.path.join(self.directory, n), ignore_errors=True)

    def _discard(self, step: int) -> None:
        """Remove a committed step: first renamed out of the listing (atomic), then deleted."""
        trash = os.path.join(self.directory, f"{_TRASH_PREFIX}{step}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
        try:
            os.rename(self._step_dir(step), trash)
        except OSError:
            return
        shutil.rmtree(trash, ignore_errors=True)

    # -- save
    def save(self, step: int, state, meta: dict | None = None) -> None:
        """Write ``state`` and ``meta`` as checkpoint ``step`` (an existing one with that step is replaced).

        A Ctrl-C of a CLI lets a save in progress finish (:func:`xsrl_jax.training.critical.critical`)."""
        with critical():
            self._save(step, state, meta)

    def _save(self, step: int, state, meta: dict | None = None) -> None:
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise CheckpointError(f"checkpoint step {step!r} in {self.directory}: step must be an int >= 0")
        step = int(step)
        meta = {} if meta is None else meta
        if not isinstance(meta, dict):
            raise self._err(step, f"meta must be a dict, got {type(meta).__name__}")
        try:
            meta_text = json.dumps(meta, sort_keys=True)
            meta_exact = cf.json_exact(json.loads(meta_text), meta)
        except (TypeError, ValueError) as e:
            raise self._err(step, f"meta is not JSON-serialisable: {e}") from e
        if not meta_exact:
            raise self._err(step, "meta would not round-trip exactly through JSON (use str keys, lists, JSON scalars)")

        paths, leaves, treedef = cf.flatten(state)
        try:
            specs = [cf.leaf_spec(p, x) for p, x in zip(paths, leaves)]
        except TypeError as e:
            raise self._err(step, f"cannot save state: {e}") from e

        os.makedirs(self.directory, exist_ok=True)
        self._remove_leftovers()
        tmp = os.path.join(self.directory, f"{_TMP_PREFIX}{step}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
        try:
            os.makedirs(tmp)
            if any(not cf.is_empty(x) for x in leaves):
                import orbax.checkpoint as ocp

                # orbax refuses zero-size arrays: they are saved as empty nodes (their shape is in the manifest)
                stored = jax.tree_util.tree_unflatten(treedef, [None if cf.is_empty(x) else x for x in leaves])
                self._orbax().save(os.path.join(tmp, _STATE), args=ocp.args.StandardSave(stored))
            with open(os.path.join(tmp, _META), "w", encoding="utf-8") as f:
                f.write(meta_text)
                f.flush()
                os.fsync(f.fileno())
            files = {rel: {"size": os.path.getsize(os.path.join(tmp, rel)), "sha256": cf.sha256(os.path.join(tmp, rel))}
                     for rel in cf.list_files(tmp)}
            manifest = {"format": _FORMAT, "step": step, "treedef": str(treedef), "leaves": specs, "files": files}
            cf.write_json_synced(os.path.join(tmp, _MANIFEST), manifest)  # the commit marker, written last
            cf.fsync_dir(tmp)

            final = self._step_dir(step)
            trash = None
            if os.path.lexists(final):
                trash = os.path.join(self.directory, f"{_TRASH_PREFIX}{step}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
                os.rename(final, trash)
            os.rename(tmp, final)  # atomic publish
            cf.fsync_dir(self.directory)
            if trash is not None:
                shutil.rmtree(trash, ignore_errors=True)
        except CheckpointError:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        except Exception as e:  # noqa: BLE001 - orbax/tensorstore/OS errors of all kinds
            shutil.rmtree(tmp, ignore_errors=True)
            raise self._err(step, f"save failed: {type(e).__name__}: {e}") from e
        self._apply_retention(keep=step)

    def _apply_retention(self, keep: int) -> None:
        if self.max_to_keep is None:
            return
        steps = self.all_steps()
        excess = len(steps) - self.max_to_keep
        for s in steps:
            if excess <= 0:
                break
            if s == keep:
                continue
            self._discard(s)
            excess -= 1

    # -- restore
    def _load_manifest(self, step: int) -> dict:
        d = self._step_dir(step)
        path = os.path.join(d, _MANIFEST)
        try:
            with open(path, encoding="utf-8") as f:
                manifest = json.load(f)
        except FileNotFoundError:
            raise self._err(step, f"corrupt or incomplete: {_MANIFEST} is missing") from None
        except (OSError, ValueError) as e:
            raise self._err(step, f"corrupt: unreadable {_MANIFEST} ({e})") from e
        if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT:
            raise self._err(step, f"corrupt: {_MANIFEST} has an unknown format")
        if manifest.get("step") != step:
            raise self._err(step, f"corrupt: {_MANIFEST} is for step {manifest.get('step')}")
        return manifest

    def _verify_files(self, step: int, manifest: dict) -> None:
        d = self._step_dir(step)
        files = manifest.get("files")
        if not isinstance(files, dict) or _META not in files:
            raise self._err(step, f"corrupt: {_MANIFEST} lists no files")
        for rel, info in files.items():
            p = os.path.join(d, *rel.split("/"))
            if not os.path.isfile(p):
                raise self._err(step, f"corrupt: file {rel} is missing")
            size = os.path.getsize(p)
            if size != info["size"]:
                raise self._err(step, f"corrupt: file {rel} has {size} bytes, expected {info['size']} (truncated?)")
            if cf.sha256(p) != info["sha256"]:
                raise self._err(step, f"corrupt: checksum mismatch in file {rel}")

    def _resolve_step(self, step: int | None) -> int:
        """``step`` (default: the latest), checked to be a committed step directory."""
        if step is None:
            if not os.path.isdir(self.directory):
                raise CheckpointError(f"no checkpoint in {self.directory} (directory does not exist)")
            step = self.latest_step()
            if step is None:
                raise CheckpointError(f"no checkpoint in {self.directory} (no committed step directory)")
        step = int(step)
        if not os.path.isdir(self._step_dir(step)):
            if not os.path.isdir(self.directory):
                raise CheckpointError(f"no checkpoint in {self.directory} (directory does not exist; step {step})")
            raise CheckpointError(
                f"no checkpoint in {self.directory} for step {step} (available steps: {self.all_steps()})"
            )
        return step

    def _read_meta_file(self, step: int) -> dict:
        try:
            with open(os.path.join(self._step_dir(step), _META), encoding="utf-8") as f:
                return json.load(f)
        except (OSError, ValueError) as e:
            raise self._err(step, f"corrupt: unreadable {_META} ({e})") from e

    def read_meta(self, step: int | None = None) -> dict:
        """The meta dict of checkpoint ``step`` (default: latest) without reading its arrays: for deciding whether to
        resume before building the template. The manifest and meta.json are verified; ``restore`` verifies the rest."""
        step = self._resolve_step(step)
        manifest = self._load_manifest(step)
        info = (manifest.get("files") or {}).get(_META)
        p = os.path.join(self._step_dir(step), _META)
        if not isinstance(info, dict) or not os.path.isfile(p):
            raise self._err(step, f"corrupt: {_META} is missing")
        if os.path.getsize(p) != info.get("size") or cf.sha256(p) != info.get("sha256"):
            raise self._err(step, f"corrupt: checksum mismatch in file {_META}")
        return self._read_meta_file(step)

    def verify(self, step: int | None = None) -> int:
        """Checks every file of checkpoint ``step`` (default: latest) against its manifest without restoring it;
        returns the step. Raises CheckpointError (missing, corrupt)."""
        step = self._resolve_step(step)  # cli: call site (resume.check_resumable)
        self._verify_files(step, self._load_manifest(step))
        return step

    def restore(self, template, step: int | None = None) -> tuple[Any, dict]:
        """Restore checkpoint ``step`` (default: latest) into the pytree structure, shapes and dtypes of ``template``.

        Returns ``(state, meta)``; ``state`` has the same pytree type as ``template`` and leaves of the template's
        kind (jax.Array with the template leaf's sharding / numpy array / python scalar).
        """
        step = self._resolve_step(step)
        d = self._step_dir(step)
        manifest = self._load_manifest(step)
        self._verify_files(step, manifest)
        meta = self._read_meta_file(step)

        # compatibility with the template: structure first, then shapes/dtypes
        t_paths, t_leaves, t_treedef = cf.flatten(template)
        try:
            t_specs = [cf.leaf_spec(p, x) for p, x in zip(t_paths, t_leaves)]
        except TypeError as e:
            raise self._err(step, f"bad template: {e}") from e
        saved = manifest["leaves"]
        s_paths = [s["path"] for s in saved]
        if s_paths != t_paths:
            for i in range(max(len(s_paths), len(t_paths))):
                sp = s_paths[i] if i < len(s_paths) else None
                tp = t_paths[i] if i < len(t_paths) else None
                if sp != tp:
                    break
            s_set, t_set = set(s_paths), set(t_paths)
            if tp is not None and tp not in s_set:
                why = f"template leaf {tp or '<root>'} is not in the checkpoint"
            elif sp is not None and sp not in t_set:
                why = f"checkpoint leaf {sp or '<root>'} is not in the template"
            else:
                why = "leaves are in a different order"
            raise self._err(
                step,
                f"incompatible tree structure ({len(s_paths)} leaves in checkpoint, {len(t_paths)} in template): "
                f"first mismatch at leaf #{i}: checkpoint {sp}, template {tp}; {why}",
            )
        for s, t in zip(saved, t_specs):
            if not cf.compatible(s, t):
                raise self._err(
                    step,
                    f"incompatible leaf {t['path'] or '<root>'}: checkpoint has {cf.fmt(s)}, template has {cf.fmt(t)}",
                )

        empty = [cf.is_empty(t) for t in t_leaves]  # zero-size leaves: nothing stored, the template leaf is the value
        if all(empty):
            return jax.tree_util.tree_unflatten(t_treedef, [self._cast(t, t) for t in t_leaves]), meta

        # orbax restore target built from what is stored (+ the template's sharding), then cast to template kinds
        targets = [None if e else self._target(s, t) for s, t, e in zip(saved, t_leaves, empty)]
        target_tree = jax.tree_util.tree_unflatten(t_treedef, targets)
        import orbax.checkpoint as ocp

        try:
            out = self._orbax().restore(os.path.join(d, _STATE), args=ocp.args.StandardRestore(target_tree))
        except Exception as e:  # noqa: BLE001
            raise self._err(step, f"corrupt: orbax could not read the state ({type(e).__name__}: {e})") from e
        o_paths, o_leaves, _ = cf.flatten(out)
        if o_paths != [p for p, e in zip(t_paths, empty) if not e]:
            raise self._err(step, "corrupt: orbax restored a different tree structure than recorded in the manifest")
        o_iter = iter(o_leaves)
        leaves = []
        for s, t, e in zip(saved, t_leaves, empty):
            if e:
                leaves.append(self._cast(t, t))
                continue
            x = next(o_iter)
            got = cf.leaf_spec(s["path"], x)
            if got["shape"] != s["shape"] or (s["kind"] != "py" and got["dtype"] != s["dtype"]):
                raise self._err(step, f"corrupt: leaf {s['path']} restored with {cf.fmt(got)}, expected {cf.fmt(s)}")
            leaves.append(self._cast(x, t))
        return jax.tree_util.tree_unflatten(t_treedef, leaves), meta

    @staticmethod
    def _target(saved: dict, t):
        import orbax.checkpoint as ocp

        if saved["kind"] == "py":
            return {"bool": bool, "int": int, "float": float, "complex": complex}[saved["dtype"]](0)
        if saved["kind"] == "np":
            return jax.ShapeDtypeStruct(tuple(saved["shape"]), jnp.dtype(saved["dtype"]))
        if isinstance(t, jax.Array):
            return ocp.utils.to_shape_dtype_struct(t)  # keeps the template's sharding; typed keys handled by orbax
        return jax.ShapeDtypeStruct(
            tuple(saved["shape"]), jnp.dtype(saved["dtype"]),
            sharding=jax.sharding.SingleDeviceSharding(jax.devices()[0]),
        )

    @staticmethod
    def _cast(x, t):
        """Give the restored leaf ``x`` the kind (python scalar / numpy / jax) of the template leaf ``t``."""
        if isinstance(t, cf.PY_SCALARS):
            return type(t)(np.asarray(x).item()) if not isinstance(x, type(t)) else x
        if isinstance(t, np.generic):
            return np.asarray(x, dtype=t.dtype)[()]
        if isinstance(t, np.ndarray):
            return np.asarray(x, dtype=t.dtype)
        if not isinstance(x, jax.Array):
            x = jax.device_put(np.asarray(x, dtype=t.dtype), t.sharding)
        if x.committed and not t.committed:
            # as the template: a jitted function's cache key holds whether each argument is committed to its device,
            # and a jit's outputs computed from uncommitted inputs are not; a committed restore would recompile it
            return _uncommitted(x)
        return x

    # -- misc
    def close(self) -> None:
        if self._ckptr is not None:
            self._ckptr.close()
            self._ckptr = None

    def __enter__(self) -> "Checkpointer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Checkpointer({self.directory!r}, max_to_keep={self.max_to_keep})"
