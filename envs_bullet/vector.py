"""B original mazes stepped together, as the XSRL script steps its 32 training envs (spec 1.4, 3.1).

``VecMaze(num_envs, seed=0, workers=DEFAULT_WORKERS, **env_kwargs)`` holds ``num_envs`` ``envs_bullet.maze.MazeEnv``:

- agent i is seeded ``seed + i + 1`` (the script's ``args.seed + i + 1``);
- srl mode staggers the horizons ``linspace(h, h + 31, B).astype(int)`` (500..531 for h = 500, B = 32: "to remove
  correlations", spec 3.1); task mode gives every agent ``h`` (100);
- ``step(actions)`` steps every agent and resets the done ones at once: the returned observation of a done agent is
  its reset observation and ``info['last_obs']`` (a full batch) holds every agent's observation before any reset,
  i.e. the o_{t+1} a learner pairs with (o_t, a_t);
- ``bumps(actions)`` is the original's ``bump_detection`` per agent (the XSRL script rejection-samples actions with
  it), computed here from the exact float64 positions without a round trip to the envs.

``workers=0`` steps all envs in this process; ``workers=k > 0`` gives each of k processes (``multiprocessing``,
spawn) a contiguous slice of the envs, driven through pipes; both give identical numbers (each env owns its RNGs).
``DEFAULT_WORKERS`` is the faster of the two on a 2-core CPU at B = 32 (measured by
``scripts/bench_maze_bullet.py``, numbers in ``docs/bench/maze_bullet_cpu.json``).
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np

from envs_bullet import maze

# in-process by default: on a loaded 2-core CPU worker processes were slower, on an idle one faster
# (BENCHMARKS.md, "The maze's two twins"; docs/bench/maze_bullet_cpu.json); pass workers=2 where they pay
DEFAULT_WORKERS = 0
STAGGER = 31  # spec 3.1: linspace(maxStep, maxStep + 31, 32)


def horizons(num_envs: int, mode: str = "srl", horizon: int | None = None) -> np.ndarray:
    """Per-agent episode lengths: staggered ``linspace(h, h + 31, B).astype(int)`` in srl mode, ``h`` in task."""
    h = maze.HORIZONS[mode] if horizon is None else int(horizon)
    if mode == "srl":
        return np.linspace(h, h + STAGGER, num_envs).astype(int)
    return np.full(num_envs, h, int)


# --------------------------------------------------------------------------------------- shared by both modes
def _step_envs(envs, actions, distractor_rgb=None):
    """Steps each env, resets the done ones; per env (obs, reward, done, info, last_obs, pos64)."""
    out = []
    for k, (env, a) in enumerate(zip(envs, actions)):
        rgb = None if distractor_rgb is None else distractor_rgb[k]
        last, r, d, info = env.step(a, distractor_rgb=rgb)
        obs = env.reset() if d else last
        out.append((obs, r, d, info, last, env.position))
    return out


def _reset_envs(envs):
    return [(env.reset(), env.position) for env in envs]


def _worker(conn, seeds, horizons_, env_kwargs):
    """A worker process: owns the envs of its slice, answers ('ok', result) or ('error', exception) per command."""
    envs = []
    try:
        try:
            envs = [maze.MazeEnv(seed=int(s), horizon=int(h), **env_kwargs) for s, h in zip(seeds, horizons_)]
        except Exception as e:  # noqa: BLE001  (reported to the parent, which raises it)
            conn.send(("error", e))
            return
        conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                conn.send(("ok", None))
                break
            try:
                if cmd == "reset":
                    out = _reset_envs(envs)
                elif cmd == "step":
                    out = _step_envs(envs, *arg)
                elif cmd == "set_state":  # one state per env of this slice
                    out = [(env.set_state(st), env.position) for env, st in zip(envs, arg)]
                elif cmd == "call":  # (method name, args): a method of every env, e.g. render_full
                    name, args = arg
                    out = [getattr(env, name)(*args) for env in envs]
                else:
                    raise ValueError(f"unknown VecMaze worker command {cmd!r}")
            except Exception as e:  # noqa: BLE001  (the worker keeps serving; the parent raises it)
                conn.send(("error", e))
            else:
                conn.send(("ok", out))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        for env in envs:
            env.close()
        conn.close()


def _stack(dicts) -> dict[str, np.ndarray]:
    return {k: np.stack([d[k] for d in dicts]) for k in dicts[0]}


class VecMaze:
    """``num_envs`` original mazes stepped together (numpy batches in and out). See the module docstring.

    Args:
      num_envs: B >= 1.
      seed: agent i gets ``seed + i + 1``.
      workers: 0 = step in this process; k > 0 = k worker processes (at most B), each owning a slice of envs.
      start_method: multiprocessing start method of the workers ('spawn' default: safe next to JAX's threads).
      **env_kwargs: ``MazeEnv`` options (mode, horizon, distractor, render, render_size, image_size); ``horizon``
        is the base of the srl stagger.
    """

    def __init__(self, num_envs: int, seed: int = 0, workers: int = DEFAULT_WORKERS, start_method: str = "spawn",
                 **env_kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int; got {num_envs!r}")
        if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 0:
            raise ValueError(f"workers must be an int >= 0 (0 = in this process); got {workers!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an int >= 0; got {seed!r}")
        if "seed" in env_kwargs:
            raise ValueError("pass seed to VecMaze itself (agent i gets seed + i + 1), not as an env option")
        valid = [o for o in maze._OPTIONS if o != "seed"]
        bad = sorted(set(env_kwargs) - set(valid))
        if bad:
            raise ValueError(f"unknown MazeEnv option(s) {bad}; valid options: {valid}")
        mode = env_kwargs.get("mode", "srl")
        if mode not in maze.MODES:
            raise ValueError(f"unknown mode {mode!r}; valid modes: {list(maze.MODES)}")
        horizon = env_kwargs.pop("horizon", None)
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer))
                                    or horizon < 1):
            raise ValueError(f"horizon must be a positive int; got {horizon!r}")
        self.num_envs, self.mode = int(num_envs), mode
        self.horizons = horizons(self.num_envs, mode, horizon)
        self.seeds = [int(seed) + i + 1 for i in range(self.num_envs)]
        self.workers = min(int(workers), self.num_envs)
        self.env_kwargs = dict(env_kwargs)
        self._envs, self._conns, self._procs, self._slices = [], [], [], []
        self._pos = np.zeros((self.num_envs, 2))  # exact float64 positions (bump tests)
        self._theta = np.zeros(self.num_envs, np.float32)
        self._closed = False
        if self.workers == 0:
            self._envs = [maze.MazeEnv(seed=s, horizon=int(h), **env_kwargs) for s, h in zip(self.seeds, self.horizons)]
            return
        ctx = mp.get_context(start_method)
        bounds = np.linspace(0, self.num_envs, self.workers + 1).round().astype(int)
        try:
            for lo, hi in zip(bounds[:-1], bounds[1:]):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker, args=(child, self.seeds[lo:hi], self.horizons[lo:hi].tolist(),
                                                          env_kwargs), daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
                self._slices.append(slice(int(lo), int(hi)))
            for c in self._conns:
                self._recv(c)
        except BaseException:
            self.close()
            raise

    # ---------------------------------------------------------------------------------------------- plumbing
    @staticmethod
    def _recv(conn):
        try:
            status, payload = conn.recv()
        except EOFError:
            raise RuntimeError("a VecMaze worker died") from None
        if status == "error":
            raise payload
        return payload

    def _broadcast(self, cmd, args_per_worker):
        """Sends one command to every worker, collects every answer (keeping the pipes in step), then raises the
        first worker error if any; the results in agent order otherwise."""
        for c, a in zip(self._conns, args_per_worker):
            c.send((cmd, a))
        out, error = [], None
        for c in self._conns:
            try:
                out.extend(self._recv(c))
            except Exception as e:  # noqa: BLE001
                error = error or e
        if error is not None:
            raise error
        return out

    def close(self) -> None:
        if getattr(self, "_closed", True):
            return
        self._closed = True
        for env in self._envs:
            env.close()
        for c in self._conns:
            try:
                c.send(("close", None))
                c.recv()
            except (OSError, EOFError, BrokenPipeError):
                pass
            c.close()
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    # ------------------------------------------------------------------------------------------------ API
    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions have shape {a.shape}; expected ({self.num_envs}, 2)")
        if not np.issubdtype(a.dtype, np.number) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1):
            rows = np.nonzero(~np.all(np.isfinite(a) & (np.abs(a) <= 1), -1))[0] if np.issubdtype(
                a.dtype, np.number) else []
            raise ValueError(f"action components must lie in [-1, 1]; bad rows {list(map(int, rows))[:8]}: "
                             f"{a[rows[:8]].tolist() if len(rows) else a.tolist()}")
        return a

    def reset(self) -> dict[str, np.ndarray]:
        """Resets every env; a dict of batches (``pixels`` uint8[B, 3, 64, 64], ``ground_truth`` float32[B, 3],
        ``goal`` float32[B, 2] in task mode, ``time`` float32[B, 1])."""
        res = _reset_envs(self._envs) if self.workers == 0 else self._broadcast("reset", [None] * self.workers)
        obs = _stack([r[0] for r in res])
        self._pos = np.stack([r[1] for r in res])
        self._theta = obs["ground_truth"][:, 2].copy()
        return obs

    def step(self, actions, distractor_rgb=None):
        """Steps every env with ``actions`` float[B, 2] (optionally the distractor colours int[B, 3]); resets the
        done ones. Returns (obs, reward float32[B], done bool[B], info) with info ``bumped``, ``end_reached``,
        ``is_success`` (task) bool/float32[B], ``steps`` int[B] (before any reset) and ``last_obs``, the
        observations before the resets (a full batch)."""
        a = self._check_actions(actions)
        if distractor_rgb is not None:
            distractor_rgb = np.asarray(distractor_rgb)
            if distractor_rgb.shape != (self.num_envs, 3):
                raise ValueError(f"distractor_rgb has shape {distractor_rgb.shape}; expected ({self.num_envs}, 3)")
            if not self.env_kwargs.get("distractor", False):
                raise ValueError("distractor_rgb given but these envs have distractor=False")
            if not np.all(np.isfinite(distractor_rgb)) or np.any((distractor_rgb < 0) | (distractor_rgb > 255)):
                raise ValueError(f"distractor colours must lie in [0, 255]; got {distractor_rgb.tolist()}")
        if self.workers == 0:
            res = _step_envs(self._envs, a, distractor_rgb)
        else:
            res = self._broadcast("step", [(a[s], None if distractor_rgb is None else distractor_rgb[s])
                                           for s in self._slices])
        obs = _stack([r[0] for r in res])
        reward = np.array([r[1] for r in res], np.float32)
        done = np.array([r[2] for r in res], bool)
        infos = [r[3] for r in res]
        info = {"bumped": np.array([i["bumped"] for i in infos], bool),
                "end_reached": np.array([i["end_reached"] for i in infos], bool),
                "steps": np.array([i["steps"] for i in infos], int),
                "last_obs": _stack([r[4] for r in res])}
        if self.mode == "task":
            info["is_success"] = np.array([i["is_success"] for i in infos], np.float32)
        self._pos = np.stack([r[5] for r in res])
        self._theta = obs["ground_truth"][:, 2].copy()
        return obs, reward, done, info

    def bumps(self, actions) -> np.ndarray:
        """bool[B]: would agent i's action move it into a wall (the original's ``bump_detection``)? Nothing moves."""
        a = self._check_actions(actions)
        new = self._pos + maze.displacement(a)
        return np.asarray(maze.collides(new[:, 0], new[:, 1]), bool)

    def positions(self) -> np.ndarray:
        """float32[B, 3]: every agent's [x, y, theta mod 2 pi] (the ground-truth state)."""
        return np.concatenate([self._pos, self._theta[:, None]], 1).astype(np.float32)

    def get_state(self) -> list[dict]:
        """Every env's ``MazeEnv.get_state()`` (plain Python values, JSON-able), in agent order: a checkpoint."""
        return self.call("get_state")

    def set_state(self, states: list[dict]) -> dict[str, np.ndarray]:
        """Restores ``get_state()``'s output (same number of envs); returns the batch of current observations."""
        if len(states) != self.num_envs:
            raise ValueError(f"{len(states)} env states for {self.num_envs} envs")
        if self.workers == 0:
            res = [(env.set_state(st), env.position) for env, st in zip(self._envs, states)]
        else:
            res = self._broadcast("set_state", [states[sl] for sl in self._slices])
        obs = _stack([r[0] for r in res])
        self._pos = np.stack([r[1] for r in res])
        self._theta = obs["ground_truth"][:, 2].copy()
        return obs

    def call(self, name: str, *args) -> list:
        """``getattr(env, name)(*args)`` on every env (e.g. ``render_full``), in agent order; for queries (a method
        that moves the robots bypasses the positions cached for ``bumps`` and ``positions``)."""
        if name.startswith("_") or not callable(getattr(maze.MazeEnv, name, None)):
            public = sorted(n for n in dir(maze.MazeEnv)
                            if not n.startswith("_") and callable(getattr(maze.MazeEnv, n)))
            raise ValueError(f"{name!r} is not a public MazeEnv method; valid: {public}")
        if self.workers == 0:
            return [getattr(env, name)(*args) for env in self._envs]
        return self._broadcast("call", [(name, args)] * self.workers)
