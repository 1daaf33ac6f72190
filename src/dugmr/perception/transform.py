"""``Tracker``: LiDAR pedestrian tracking as a TorchRL transform (scan + odometry -> tracks), batched.

The transform owns a :class:`~dugmr.perception.tracking.TrackState` with one row per environment; ``_call``
advances it by one scan, ``_reset`` forgets the tracks of the environments being reset (the ``"_reset"``
mask, or all of them) and starts them on the reset scan. :class:`TrackerCore` is the same machinery without
TorchRL, for deployment on a live scan or for scripts.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from dugmr.config import ConfigError
from dugmr.perception import kernels
from dugmr.perception.config import TrackerConfig, tracker_config
from dugmr.perception.tracking import OUTPUT_KEYS, Model, TrackState, robot_frame_outputs, step_torch
from dugmr.sim.geometry import check_scan_length


class TrackerCore:
    """Batched tracker state and step, independent of TorchRL.

    Args:
        cfg: tracker configuration (a :class:`TrackerConfig` or a mapping).
        device: device of the state tensors.

    Examples:
        >>> core = TrackerCore()
        >>> out = core.step(torch.full((1, 360), float("inf")), torch.zeros(1, 5))
        >>> out["mean"].shape, out["valid"].any().item()
        (torch.Size([1, 16, 4]), False)
    """

    def __init__(self, cfg: TrackerConfig | Mapping[str, Any] | None = None, device: Any = "cpu"):
        self.cfg = tracker_config(cfg)
        self.device = torch.device(device)
        self.model = Model.build(self.cfg, self.device)
        self._state: TrackState | None = None
        self._arrays: tuple | None = None  # numpy views of the state for the numba kernel
        self._raw_clusters: Any = None
        self._pool = kernels.OutputPool()  # output blocks reused once the caller has let go of them
        backend = self.cfg.backend
        if backend == "numba" and not kernels.AVAILABLE:
            raise RuntimeError("tracker backend 'numba' requested but numba is not installed")
        if backend == "numba" and self.device.type != "cpu":
            raise RuntimeError("tracker backend 'numba' runs on CPU tensors only; use backend='torch'")
        if backend == "numba" and self.cfg.association.method == "hungarian":
            raise ConfigError("association.method='hungarian' runs on the torch backend only (scipy)")
        self.use_numba = (
            backend == "numba"
            or (backend == "auto" and self.device.type == "cpu" and kernels.AVAILABLE
                and self.cfg.association.method == "greedy")
        )
        self._fp, self._ip = kernels.params(self.cfg)

    def __getstate__(self) -> dict[str, Any]:
        # The numpy views must alias this object's own state tensors: a copy (deepcopy, pickling) rebuilds
        # them from its copied state on its first step, instead of writing into arrays no tensor sees.
        return {**self.__dict__, "_arrays": None, "_pool": kernels.OutputPool()}

    def get_state(self) -> dict[str, Any]:
        """A copy of the tracks and the last scan's clusters (checkpointing; :meth:`set_state` restores)."""
        return copy.deepcopy({"state": self._state, "clusters": self._raw_clusters})

    def set_state(self, state: dict[str, Any]) -> None:
        self.state = copy.deepcopy(state["state"])  # the setter drops the numba views of the old state
        self._raw_clusters = copy.deepcopy(state["clusters"])

    @property
    def last_clusters(self) -> dict[str, torch.Tensor] | None:
        """Kept clusters of the last scan, robot frame: centre [B, K, 2], range, static_frac, valid [B, K]."""
        raw = self._raw_clusters
        return kernels.clusters_dict(raw) if isinstance(raw, tuple) else raw

    def kernel_inputs(self) -> tuple[tuple, Any, Any]:
        """The numba kernel's inputs: numpy views of the state (made on first use, made again after the
        state is replaced), and the float and int parameter arrays. The state must exist."""
        if self._arrays is None:
            assert self.state is not None, "no tracker state yet"
            self._arrays = kernels.views(self.state, self.model)
        return self._arrays, self._fp, self._ip

    def record_clusters(self, raw: tuple[Any, Any]) -> None:
        """Set the clusters of the last scan, as the kernel returns them (for :attr:`last_clusters`), where
        a step ran outside :meth:`step` (the optional overlap, :mod:`dugmr.perception.overlap`)."""
        self._raw_clusters = raw

    @property
    def state(self) -> TrackState | None:
        """The tracker state (None before the first scan)."""
        return self._state

    @state.setter
    def state(self, value: TrackState | None) -> None:
        self._state = value
        self._arrays = None

    def _empty(self, batch: int) -> TrackState:
        cells = self.cfg.static_map.size**2 + 1  # one spare cell takes the invalid returns (torch path)
        return TrackState.empty(batch, self.cfg.max_tracks, cells, self.device, models=self.model.f.shape[0])

    def check_inputs(self, scan: torch.Tensor, odom: torch.Tensor) -> None:
        """Raise a ``ValueError`` naming the expected shape when ``scan`` [B, R] or ``odom`` [B, >=3] is wrong (a
        :class:`~dugmr.errors.ScanError` for a scan of another length than ``TrackerConfig.num_beams``)."""
        check_scan_length(scan, self.cfg.num_beams, "tracker")
        if odom.dim() != 2 or odom.shape[0] != scan.shape[0] or odom.shape[-1] < 3:
            raise ValueError(f"odom has shape {tuple(odom.shape)}; expected [{scan.shape[0]}, >=3] (x, y, yaw, ...)")

    def reset(self, mask: torch.Tensor | None = None, batch: int | None = None) -> None:
        """Forget the tracks of the environments where ``mask`` [B] is True (all when None)."""
        if self.state is None or (batch is not None and batch != self.state.batch):
            if batch is None:
                return  # nothing tracked yet: the first step creates the state
            self.state = self._empty(batch)
            return
        if self.use_numba:
            if self._arrays is None:
                self._arrays = kernels.views(self.state, self.model)
            kernels.reset(self._arrays, mask)
        else:
            self.state.reset_(None if mask is None else mask.reshape(-1).to(self.device))

    def step(
        self, scan: torch.Tensor, odom: torch.Tensor, active: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Advance the tracker by one scan and return the tracks in the scan's robot frame.

        Args:
            scan: ranges [B, R] or [R] (a single live scan); NaN, inf and out-of-range returns are invalid.
            odom: pose [B, >=3] or [>=3]: x, y, yaw of the robot in the odometry frame at the scan.
            active: [B] bool, environments to step (the others keep their tracks; all when None).

        Returns:
            ``Tracker``'s key schema (see :class:`Tracker`), with the batch dimension of the inputs.
        """
        single = scan.dim() == 1
        if single:
            scan, odom = scan[None], odom[None]
            active = None if active is None else active.reshape(1)
        self.check_inputs(scan, odom)
        b = scan.shape[0]
        if self.state is None or self.state.batch != b:
            self.state = self._empty(b)
        scan, odom = scan.to(self.device), odom.to(self.device)
        if active is not None:
            active = active.reshape(b).to(device=self.device, dtype=torch.bool)
        if self.use_numba:
            if self._arrays is None:
                self._arrays = kernels.views(self.state, self.model)
            out, self._raw_clusters = kernels.step(
                self.state, scan, odom, self._arrays, self._fp, self._ip, active, self._pool
            )
        else:
            self.state, clusters = step_torch(self.state, scan, odom, self.cfg, self.model, active)
            self._raw_clusters = {
                "centre": clusters.centre, "range": clusters.range, "static_frac": clusters.flag_frac,
                "valid": clusters.valid,
            }
            out = robot_frame_outputs(self.state, odom, self.cfg)
        if single:
            out = {k: v[0] for k, v in out.items()}
        return out


class Tracker(Transform):
    """LiDAR clustering, gated association and constant-velocity Kalman tracking of pedestrians.

    Reads ``scan`` [B, R] and ``odom`` [B, 5] (x, y, yaw, v, w in the odometry frame) and writes, for M =
    ``cfg.max_tracks`` slots per environment::

        ("tracks", "mean")       [B, M, 4]    float32  x, y, vx, vy in the CURRENT robot frame (x forward,
                                                       y left); the velocity is the pedestrian's own motion
                                                       over the ground, rotated into the robot frame (not
                                                       relative to the moving robot)
        ("tracks", "cov")        [B, M, 4, 4] float32  full covariance of ``mean`` in the robot frame
                                                       (position block [:2, :2], velocity block [2:, 2:])
        ("tracks", "valid")      [B, M]       bool     confirmed tracks that have shown motion (the ones to
                                                       use); other slots hold mean 0 and covariance I
        ("tracks", "id")         [B, M]       int64    stable id, unique within an episode; -1 where invalid
        ("tracks", "age")        [B, M]       float32  seconds since the track's first cluster
        ("tracks", "hits")       [B, M]       int64    clusters assigned over the track's life
        ("tracks", "confirmed")  [B, M]       bool     confirmed tracks, moving or not (static furniture too)
        ("tracks", "mean_odom")  [B, M, 4]    float32  ``mean`` in the odometry (world) frame

    Tracks are kept in the odometry frame so that the robot's own motion creates no apparent velocity, and
    are transformed into the robot frame of each scan on output. ``_reset`` clears the tracks of the
    environments flagged by ``"_reset"`` (all on a full reset). Ground truth (``truth``) is never read.

    ``step_hook`` (None by default) is an object with ``collect(scan) -> outputs | None``: outputs already
    computed for this very ``scan`` during the simulator's step, or None (the tracker then steps itself).
    The optional overlap (``TrackerConfig.overlap``, off by default; :mod:`dugmr.perception.overlap`) sets
    it at the first full reset where it can run; ``overlap_status`` says what was decided.

    Args:
        cfg: a :class:`~dugmr.perception.config.TrackerConfig` or a mapping of its fields.
        scan_key: key of the scan.
        odom_key: key of the odometry.
        out_key: root key of the outputs.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from dugmr import make_env
        >>> env = TransformedEnv(make_env(4, seed=0), Tracker())
        >>> td = env.rollout(5)
        >>> td["next", "tracks", "cov"].shape
        torch.Size([4, 5, 16, 4, 4])
    """

    def __init__(
        self,
        cfg: TrackerConfig | Mapping[str, Any] | None = None,
        scan_key: str = "scan",
        odom_key: str = "odom",
        out_key: str = "tracks",
    ):
        self.cfg = tracker_config(cfg)
        super().__init__(in_keys=[scan_key, odom_key], out_keys=[(out_key, k) for k in OUTPUT_KEYS])
        self.scan_key, self.odom_key, self.out_key = scan_key, odom_key, out_key
        self.core = TrackerCore(self.cfg)
        # The step hook: an object whose collect(scan) returns this step's outputs for ``scan`` when they were
        # computed already (during the simulator's step), else None. Set at the first full reset by the
        # optional overlap (TrackerConfig.overlap, dugmr.perception.overlap); None otherwise.
        self.step_hook: Any = None
        self.overlap_status = "off: TrackerConfig.overlap is False" if not self.cfg.overlap else "not attached yet"

    # --- TorchRL hooks ------------------------------------------------------------------------------

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        scan = next_tensordict.get(self.scan_key)
        out = None if self.step_hook is None else self.step_hook.collect(scan)
        if out is None:
            out = self.core.step(scan, next_tensordict.get(self.odom_key))
        return self._write(next_tensordict, out)

    def get_state(self) -> dict[str, Any]:
        """The tracker's state, copied (checkpointing mid-episode; see ``dugmr.envs.env_state``)."""
        return self.core.get_state()

    def set_state(self, state: dict[str, Any]) -> None:
        self.core.set_state(state)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Standalone use: one tracking step on ``tensordict`` (e.g. a live scan), outputs written into it."""
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        scan = tensordict_reset.get(self.scan_key)
        odom = tensordict_reset.get(self.odom_key)
        b = scan.shape[0] if scan.dim() > 1 else 1
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(-1).to(torch.bool)
        self.core.reset(mask, batch=b)
        out = self.core.step(scan, odom, active=mask)
        if self.cfg.overlap and self.step_hook is None and mask is None:
            self._attach_overlap(b)
        return self._write(tensordict_reset, out)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        self._check_parent(observation_spec)
        shape = tuple(observation_spec.shape)
        m = self.cfg.max_tracks
        bm = (*shape, m)
        f32 = torch.float32
        observation_spec[self.out_key] = Composite(
            mean=Unbounded(shape=(*bm, 4), dtype=f32),
            cov=Unbounded(shape=(*bm, 4, 4), dtype=f32),
            valid=Categorical(2, shape=bm, dtype=torch.bool),
            id=Unbounded(shape=bm, dtype=torch.int64),
            age=Unbounded(shape=bm, dtype=f32),
            hits=Unbounded(shape=bm, dtype=torch.int64),
            confirmed=Categorical(2, shape=bm, dtype=torch.bool),
            mean_odom=Unbounded(shape=(*bm, 4), dtype=f32),
            shape=shape,
        )
        return observation_spec

    # --- helpers ------------------------------------------------------------------------------------

    def _attach_overlap(self, batch: int) -> None:
        """Let the simulator's step run this tracker on a second core (``TrackerConfig.overlap``, off by
        default); ``overlap_status`` says what was decided. The overlap imports nothing from this module."""
        from dugmr.perception.overlap import attach

        self.step_hook, self.overlap_status = attach(self.core, batch, self.parent, (self.scan_key, self.odom_key))

    def _check_parent(self, observation_spec: Composite) -> None:
        """Fail at construction, not mid-rollout, when the env's scan or dt disagree with the config."""
        r = observation_spec[self.scan_key].shape[-1]
        if r != self.cfg.num_beams:
            raise ValueError(
                f"the env's {self.scan_key!r} has {r} beams; the tracker expects "
                f"TrackerConfig.num_beams={self.cfg.num_beams}"
            )
        base = getattr(self.parent, "base_env", None) if self.parent is not None else None
        env_cfg = getattr(base, "cfg", None)
        if env_cfg is not None:
            if abs(env_cfg.dt - self.cfg.dt) > 1e-9:
                raise ConfigError(f"TrackerConfig.dt={self.cfg.dt} differs from the env's dt={env_cfg.dt}")
            lid = getattr(env_cfg, "lidar", None)
            if lid is not None and abs(lid.range_max - self.cfg.range_max) > 1e-9:
                raise ConfigError(
                    f"TrackerConfig.range_max={self.cfg.range_max} differs from the env's "
                    f"lidar.range_max={lid.range_max}"
                )

    def _write(self, td: TensorDictBase, out: dict[str, torch.Tensor]) -> TensorDictBase:
        # The outputs are freshly allocated with known shapes: skip TensorDict's per-entry validation
        # (8 us of the 500 us budget at B=64), where this tensordict version offers it.
        make = getattr(TensorDict, "_new_unsafe", TensorDict)
        td.set(self.out_key, make(out, batch_size=td.batch_size, device=td.device))
        return td
