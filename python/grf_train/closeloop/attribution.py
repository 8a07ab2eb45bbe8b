"""Attribution: fit the vocabulary's effects to the residual, rank them, decide.

Every candidate set of effects is fitted on the *fit* part of the log (the first part, in time)
and scored on the *held-out* part (the rest), on both physical views stacked (joint and
momentum view residuals, stance samples only):

- linear effects (``hip_coulomb``, ``knee_coulomb``, ``hip_viscous``, ``knee_viscous``,
  ``guide_friction``, ``torque_scale``, ``extra_base_mass``, and the added ``grf_offset``) by
  least squares on their GRF signatures through the model (see :mod:`views`);
- ``state_delay`` by a search over whole-sample shifts of the logged joint states (views are
  recomputed for each shift);
- ``sensor_lag`` by a search over first-order-lag time constants applied to the predictions
  (grid, then golden-section refinement), the linear signatures lagged alike.

Uncertainties come from a bootstrap over 1 s blocks of the fit part (nonlinear parameters are
re-searched on the cached grid for each resample). Effects are selected by forward selection:
an effect enters when it lowers the held-out mean square error by at least ``MIN_GAIN`` (relative)
and the held-out RMSE by at least ``MIN_GAIN_N`` (absolute, N; or removes ``MATERIAL_SHARE``
of the held-out MSE), and an information criterion with a ``ln(n_eff)`` penalty per parameter (BIC-like, with the
effective sample count ``n_eff`` from the residual's autocorrelation), when its parameter is
physical (non-negative where the robot file requires it) and significant (``|p| >= 3 sigma``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from grf_train.closeloop.robot import RobotParams
from grf_train.closeloop.signals import lag_filter
from grf_train.closeloop.torque_views import TorqueViews, compute_torque_views
from grf_train.closeloop.views import LINEAR_EFFECTS, Views, compute_views

NONLINEAR = ("state_delay", "sensor_lag")
VOCABULARY = (
    "hip_coulomb",
    "knee_coulomb",
    "hip_viscous",
    "knee_viscous",
    "guide_friction",
    "state_delay",
    "torque_scale",
    "extra_base_mass",
    "sensor_lag",
    "grf_offset",
)
# Effects not in the robot file's vocabulary (reported, not written to the robot TOML).
EXTRA_EFFECTS = ("grf_offset",)
UNITS = dict(LINEAR_EFFECTS, state_delay="s", sensor_lag="s")
NONNEGATIVE = {
    "hip_coulomb",
    "knee_coulomb",
    "hip_viscous",
    "knee_viscous",
    "guide_friction",
    "extra_base_mass",
}
MIN_GAIN = 0.10  # minimum relative reduction of held-out MSE for an effect to be selected
MIN_T = 3.0  # minimum |parameter| / sigma
MIN_GAIN_N = 0.03  # minimum held-out RMSE reduction (N) for an effect to be material ...
MATERIAL_SHARE = 0.25  # ... unless it removes at least this share of the held-out MSE
LAG_GRID_S = (0.0, 0.001, 0.002, 0.003, 0.005, 0.007, 0.01, 0.013, 0.016, 0.02, 0.025,
              0.03, 0.04, 0.05, 0.065, 0.08, 0.1)
MAX_DELAY_S = 0.03
CONFOUND_CORR = 0.9  # |correlation| of two signatures above which they are reported as confounded
VIEWS = ("joint", "momentum", "hip_torque", "knee_torque")


@dataclass
class Setting:
    """Per-block Gram matrices of ``[X, y]`` for one (delay, lag) setting, per view (weighted)."""

    delay: int
    lag: float
    grams: np.ndarray  # (blocks, views, p + 1, p + 1)
    counts: np.ndarray  # (blocks, views)


@dataclass
class Fit:
    """One candidate set's fit: parameters (SI), sigmas, held-out errors."""

    effects: tuple[str, ...]
    params: dict[str, float]
    sigma: dict[str, float]
    fit_mse: float
    heldout_mse: float
    heldout_mse_view: dict[str, float]
    n_params: int
    physical: bool
    setting: tuple[int, float] = (0, 0.0)
    theta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    boot_theta: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def param_value(self, name: str) -> float:
        """The parameter in the robot file's convention (torque_scale as a factor)."""
        return self.params[name]


@dataclass
class LogPart:
    """One log of the analysis: its rows' place in the stacked design, masks and split."""

    name: str
    cols: dict[str, np.ndarray]
    start: int  # first row in the stacked design
    n: int
    stance: np.ndarray  # (n,) rows of the GRF views
    tmask: np.ndarray  # (2, n) rows of the hip and knee torque views
    split_index: int  # first held-out row (local)
    block: np.ndarray  # (n,) global block index
    fit_blocks: np.ndarray  # (blocks of this log,) bool

    @property
    def mask(self) -> np.ndarray:
        """(n, views) rows used by each view."""
        return np.stack([self.stance, self.stance, self.tmask[0], self.tmask[1]], axis=1)


# Fewest usable rows for a view of a log to enter the fit (fewer: the view is left out).
MIN_VIEW_ROWS = 500
# Noise scale (N) the torque views are weighted against when no log has GRF rows.
REF_NOISE_N = 0.05
# Floor of a torque view's noise estimate, N m.
TORQUE_NOISE_FLOOR = 1e-4


class Attributor:
    """Fits effect candidates to one or several logs of one robot (see module docstring).

    Every log contributes the views that apply to its rows: stance rows the GRF views
    (``joint``, ``momentum``), off-ground rows the joint-torque views (``hip_torque``,
    ``knee_torque``). All views share one set of effect parameters; each log is split in time
    into its own fit and held-out part. The torque views are weighted by the ratio of the GRF
    views' noise to their own (each view's residual after its own full linear fit), so that
    newtons and newton metres enter the fit at their measurement precision.
    """

    def __init__(
        self,
        p: RobotParams,
        cols: dict[str, np.ndarray] | list[dict[str, np.ndarray]],
        dt: float,
        fit_fraction: float = 2.0 / 3.0,
        block_s: float = 1.0,
        window_s: float = 0.031,
        bootstrap: int = 200,
        seed: int = 0,
        names: list[str] | None = None,
    ) -> None:
        logs = [cols] if isinstance(cols, dict) else list(cols)
        if not logs:
            raise ValueError("no log to analyse")
        names = list(names) if names else [f"log{i + 1}" for i in range(len(logs))]
        self.p, self.dt, self.window_s = p, dt, window_s
        self.cols = logs[0]
        self.lin = list(LINEAR_EFFECTS)
        self._views: dict[tuple[int, int], tuple[Views, TorqueViews]] = {}
        self.parts: list[LogPart] = []
        bl = max(1, int(round(block_s / dt)))
        start, block_off = 0, 0
        fit_blocks = []
        for k, (c, name) in enumerate(zip(logs, names, strict=True)):
            n = len(c["grf"])
            v = compute_views(p, c, dt, 0, window_s)
            tv = compute_torque_views(p, c, dt, 0, window_s, linear=tuple(self.lin))
            stance = v.stance.copy()
            tmask = tv.mask.copy()
            if stance.sum() < MIN_VIEW_ROWS:
                stance[:] = False
            for j in range(2):
                if tmask[j].sum() < MIN_VIEW_ROWS:
                    tmask[j] = False
            if not stance.any() and not tmask.any():
                raise ValueError(f"{name}: fewer than {MIN_VIEW_ROWS} usable stance or off-ground samples: nothing to fit")
            block = np.arange(n) // bl
            nb = int(block[-1]) + 1
            split = int(round(fit_fraction * n))
            fb = np.arange(nb) < block[min(split, n - 1)]
            if fb.sum() < 2 or (~fb).sum() < 1:
                raise ValueError(f"{name}: log too short for a fit/held-out split (need at least 3 s)")
            self._views[(k, 0)] = (v, tv)
            self.parts.append(LogPart(name, c, start, n, stance, tmask, split, block + block_off, fb))
            fit_blocks.append(fb)
            start += n
            block_off += nb
        if sum(int(pt.mask.sum()) for pt in self.parts) < 1000:
            raise ValueError("fewer than 1000 stance samples: nothing to fit")
        self.block = np.concatenate([pt.block for pt in self.parts])
        self.nblocks = block_off
        self.fit_blocks = np.concatenate(fit_blocks)
        self.held_blocks = ~self.fit_blocks
        self.mask = np.concatenate([pt.mask for pt in self.parts], axis=0)  # (N, views)
        # Single-log views of the first log (its stance rows, split) for callers of one log.
        self.stance = self.parts[0].stance
        self.split_index = self.parts[0].split_index
        self._settings: dict[tuple[int, float], Setting] = {}
        self.bootstrap = bootstrap
        rng = np.random.default_rng(seed)
        counts = np.zeros((bootstrap, self.nblocks))
        for pt in self.parts:  # stratified: each log's fit blocks resampled within the log
            ids = np.unique(pt.block)[pt.fit_blocks]
            draws = rng.choice(ids, size=(bootstrap, len(ids)))
            counts += np.stack([np.bincount(d, minlength=self.nblocks) for d in draws])
        self._boot_counts = counts.astype(float)
        self.max_delay = int(round(MAX_DELAY_S / dt))
        self.signature_corr: dict[tuple[str, str], float] = {}
        self.weights = np.ones(len(VIEWS))
        self.noise = self._view_noise()
        grf_noise = [self.noise[v] for v in range(2) if np.isfinite(self.noise[v])]
        ref = float(np.mean(grf_noise)) if grf_noise else REF_NOISE_N
        for v in range(2, len(VIEWS)):
            if np.isfinite(self.noise[v]):
                self.weights[v] = (ref / max(self.noise[v], TORQUE_NOISE_FLOOR)) ** 2
        self._settings.clear()

    @property
    def multi(self) -> bool:
        """Several logs, or views beyond the two GRF views."""
        return len(self.parts) > 1 or bool(self.mask[:, 2:].any())

    def _view_noise(self) -> np.ndarray:
        """Per view, the RMS residual (N or N m) on the fit part after that view's own fit of
        every linear effect with a signature in it (NaN for a view without rows)."""
        st = self.setting(0, 0.0)
        out = np.full(len(VIEWS), np.nan)
        for v in range(len(VIEWS)):
            g = st.grams[self.fit_blocks, v].sum(axis=0)
            n = st.counts[self.fit_blocks, v].sum()
            if n < 1:
                continue
            idx = [i for i in range(len(self.lin)) if g[i, i] > 1e-12 * max(g[-1, -1], 1e-300)]
            _, sse, _ = self._solve_gram(g, idx)
            out[v] = math.sqrt(max(sse, 0.0) / n)
        return out

    # ----- settings -------------------------------------------------------------------------
    def views(self, delay: int, k: int = 0) -> Views:
        """GRF views of log ``k`` with the joint states advanced by ``delay`` samples (cached)."""
        return self._both(delay, k)[0]

    def torque_views(self, delay: int, k: int = 0) -> TorqueViews:
        """Joint-torque views of log ``k`` with the joint states advanced by ``delay`` samples."""
        return self._both(delay, k)[1]

    def _both(self, delay: int, k: int) -> tuple[Views, TorqueViews]:
        key = (k, int(delay))
        if key not in self._views:
            pt = self.parts[k]
            v0, tv0 = self._views[(k, 0)]
            self._views[key] = (
                compute_views(self.p, pt.cols, self.dt, delay, self.window_s, stance=v0.stance),
                compute_torque_views(self.p, pt.cols, self.dt, delay, self.window_s, mask=tv0.mask,
                                     linear=tuple(self.lin)),
            )
        return self._views[key]

    def design_log(self, k: int, delay: int, lag: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log ``k``'s design ``X`` (n, views, p), residual target ``y`` (n, views) and the
        measured signal of each view (n, views): GRF (N) for the GRF views, the logged torque
        (N m) for the torque views. Unweighted."""
        v, tv = self._both(delay, k)
        st = v.contact  # predictions are the GRF in contact, zero in flight (before any lag)
        pj = np.where(st, v.joint, 0.0)
        pm = np.where(st, v.momentum, 0.0)
        xj = np.stack([np.where(st, v.sig_joint[e], 0.0) for e in self.lin], axis=1)
        xm = np.stack([np.where(st, v.sig_momentum[e], 0.0) for e in self.lin], axis=1)
        both = np.concatenate([pj[:, None], pm[:, None], xj, xm], axis=1)
        if lag > 0:  # a load-cell lag acts on the GRF views only
            both = lag_filter(both, lag, self.dt)
        pl = len(self.lin)
        n = len(v.grf)
        y = np.zeros((n, len(VIEWS)))
        meas = np.zeros((n, len(VIEWS)))
        y[:, 0] = v.grf - both[:, 0]
        y[:, 1] = v.grf - both[:, 1]
        meas[:, 0] = meas[:, 1] = v.grf
        x = np.zeros((n, len(VIEWS), pl))
        x[:, 0] = both[:, 2 : 2 + pl]
        x[:, 1] = both[:, 2 + pl :]
        for j in range(2):
            y[:, 2 + j] = tv.measured[j] - tv.model[j]
            meas[:, 2 + j] = tv.measured[j]
            x[:, 2 + j] = np.stack([tv.sig[e][j] for e in self.lin], axis=1)
        return x, y, meas

    def design(self, delay: int, lag: float) -> tuple[np.ndarray, np.ndarray]:
        """Stacked design ``X`` (N, views, p) and target ``y`` (N, views) of all logs."""
        parts = [self.design_log(k, delay, lag)[:2] for k in range(len(self.parts))]
        return np.concatenate([a for a, _ in parts]), np.concatenate([b for _, b in parts])

    def setting(self, delay: int, lag: float) -> Setting:
        """Per-block Grams for a (delay samples, lag s) setting (cached)."""
        key = (int(delay), round(float(lag), 5))
        if key in self._settings:
            return self._settings[key]
        x, y = self.design(*key)
        z = np.concatenate([x, y[:, :, None]], axis=2)  # (N, views, p+1)
        z = np.where(self.mask[:, :, None], z * np.sqrt(self.weights)[None, :, None], 0.0)
        pp = z.shape[2]
        nv = z.shape[1]
        grams = np.zeros((self.nblocks, nv, pp, pp))
        counts = np.zeros((self.nblocks, nv))
        edges = np.flatnonzero(np.diff(self.block)) + 1
        starts = np.concatenate([[0], edges])
        ends = np.concatenate([edges, [len(self.block)]])
        for b, (s, e) in enumerate(zip(starts, ends, strict=True)):
            zb = z[s:e]
            grams[b] = np.einsum("nvi,nvj->vij", zb, zb)
            counts[b] = self.mask[s:e].sum(axis=0)
        st = Setting(key[0], key[1], grams, counts)
        self._settings[key] = st
        return st

    # ----- solving --------------------------------------------------------------------------
    @staticmethod
    def _solve_gram(g: np.ndarray, idx: list[int]) -> tuple[np.ndarray, float, int]:
        yy = g[-1, -1]
        if not idx:
            return np.zeros(0), float(yy), 0
        a = g[np.ix_(idx, idx)]
        c = g[idx, -1]
        ridge = 1e-9 * np.trace(a) / len(idx) + 1e-12
        theta = np.linalg.solve(a + ridge * np.eye(len(idx)), c)
        return theta, float(yy - theta @ c), 0

    def _solve(self, st: Setting, idx: list[int], blocks: np.ndarray) -> tuple[np.ndarray, float, int]:
        g = st.grams[blocks].sum(axis=(0, 1))
        n = int(st.counts[blocks].sum())
        theta, sse, _ = self._solve_gram(g, idx)
        return theta, sse, n

    def _sse(self, st: Setting, idx: list[int], theta: np.ndarray, blocks: np.ndarray, view: int | None = None) -> tuple[float, int]:
        g = st.grams[blocks].sum(axis=0)  # (2, pp, pp)
        cnt = st.counts[blocks].sum(axis=0)
        if view is None:
            g = g.sum(axis=0)
            n = int(cnt.sum())
        else:
            g = g[view]
            n = int(cnt[view])
        yy = g[-1, -1]
        if not idx:
            return float(yy), n
        a = g[np.ix_(idx, idx)]
        c = g[idx, -1]
        return float(yy - 2 * theta @ c + theta @ a @ theta), n

    def _best_setting(self, effects: tuple[str, ...], blocks: np.ndarray, refine: bool = True) -> Setting:
        idx = [self.lin.index(e) for e in effects if e in self.lin]
        use_delay = "state_delay" in effects
        use_lag = "sensor_lag" in effects
        delays = list(range(0, self.max_delay + 1)) if use_delay else [0]
        lags = list(LAG_GRID_S) if use_lag else [0.0]

        def cost(d: int, lag: float) -> float:
            return self._solve(self.setting(d, lag), idx, blocks)[1]

        if use_delay and use_lag:
            d, lag = 0, 0.0
            for _ in range(3):  # coordinate descent on the grids
                d = min(delays, key=lambda k: cost(k, lag))
                lag = min(lags, key=lambda t: cost(d, t))
        else:
            d, lag = min(((k, t) for k in delays for t in lags), key=lambda s: cost(*s))
        if use_lag and refine:
            lag = self._refine_lag(d, lag, idx, blocks)
        return self.setting(d, lag)

    def _refine_lag(self, d: int, lag: float, idx: list[int], blocks: np.ndarray) -> float:
        grid = list(LAG_GRID_S)
        i = grid.index(lag) if lag in grid else 0
        lo = grid[max(0, i - 1)]
        hi = grid[min(len(grid) - 1, i + 1)]
        gr = (math.sqrt(5) - 1) / 2
        a, b = lo, hi
        c1, c2 = b - gr * (b - a), a + gr * (b - a)

        def f(t: float) -> float:
            return self._solve(self.setting(d, t), idx, blocks)[1]

        f1, f2 = f(c1), f(c2)
        for _ in range(12):
            if f1 < f2:
                b, c2, f2 = c2, c1, f1
                c1 = b - gr * (b - a)
                f1 = f(c1)
            else:
                a, c1, f1 = c1, c2, f2
                c2 = a + gr * (b - a)
                f2 = f(c2)
        best = (c1 + c2) / 2
        return best if f(best) < f(lag) else lag

    # ----- candidates -----------------------------------------------------------------------
    def fit(self, effects: tuple[str, ...]) -> Fit:
        """Fit one candidate set on the fit part; score it on the held-out part."""
        effects = tuple(effects)
        st = self._best_setting(effects, self.fit_blocks)
        lin_e = [e for e in effects if e in self.lin]
        idx = [self.lin.index(e) for e in lin_e]
        theta, sse, n = self._solve(st, idx, self.fit_blocks)
        hs, hn = self._sse(st, idx, theta, self.held_blocks)
        per_view = {}
        for vi, vn in enumerate(VIEWS):
            s, c = self._sse(st, idx, theta, self.held_blocks, vi)
            if c > 0:  # unweighted: N^2 (GRF views) or (N m)^2 (torque views)
                per_view[vn] = s / c / self.weights[vi]
        params: dict[str, float] = {}
        for e, th in zip(lin_e, theta, strict=True):
            params[e] = float(1.0 + th) if e == "torque_scale" else float(th)
        if "state_delay" in effects:
            params["state_delay"] = self._refine_delay(st, idx) * self.dt
        if "sensor_lag" in effects:
            params["sensor_lag"] = st.lag
        sigma, boot = self._bootstrap(effects, lin_e, idx, st)
        physical = all(params[e] >= 0 for e in lin_e if e in NONNEGATIVE)
        if "torque_scale" in params:
            physical = physical and params["torque_scale"] > 0
        return Fit(
            effects=effects,
            params=params,
            sigma=sigma,
            fit_mse=sse / max(n, 1),
            heldout_mse=hs / max(hn, 1),
            heldout_mse_view=per_view,
            n_params=len(effects),
            physical=physical,
            setting=(st.delay, st.lag),
            theta=theta,
            boot_theta=boot,
        )

    def _refine_delay(self, st: Setting, idx: list[int]) -> float:
        """The delay (samples) at the vertex of the parabola through the fit-part cost at the
        best whole-sample delay and its neighbours: the views are evaluated at whole samples,
        but a delay need not be one (a logged force is the mean over the period that starts at
        its row, half a sample after the state). Within half a sample of the best one."""
        d = st.delay
        if d <= 0 or d >= self.max_delay:
            return float(d)
        c = [self._solve(self.setting(k, st.lag), idx, self.fit_blocks)[1] for k in (d - 1, d, d + 1)]
        curv = c[0] - 2 * c[1] + c[2]
        if curv <= 0:
            return float(d)
        return d + float(np.clip(0.5 * (c[0] - c[2]) / curv, -0.5, 0.5))

    def _bootstrap(self, effects: tuple[str, ...], lin_e: list[str], idx: list[int], st: Setting) -> tuple[dict[str, float], np.ndarray]:
        """Bootstrap sigmas of a fit's parameters and the resampled linear parameters (B, k)."""
        nonlin = [e for e in effects if e in NONLINEAR]
        cands = [st]
        if nonlin:
            cands = [
                s
                for s in self._settings.values()
                if ("state_delay" in nonlin or s.delay == st.delay)
                and ("sensor_lag" in nonlin or s.lag == st.lag)
            ]
        counts = self._boot_counts  # (B, blocks)
        nb = counts.shape[0]
        best_sse = np.full(nb, np.inf)
        best_th = np.zeros((nb, len(idx)))
        best_set = np.zeros(nb, dtype=int)
        k = len(idx)
        for ci, s in enumerate(cands):
            pp = s.grams.shape[-1]
            g = (counts @ s.grams.sum(axis=1).reshape(self.nblocks, -1)).reshape(nb, pp, pp)
            yy = g[:, -1, -1]
            if k:
                a = g[:, idx][:, :, idx] + 1e-12 * np.eye(k)
                c = g[:, idx, -1]
                try:
                    th = np.linalg.solve(a, c[:, :, None])[:, :, 0]
                except np.linalg.LinAlgError:
                    continue
                sse = yy - np.einsum("bi,bi->b", th, c)
            else:
                th, sse = np.zeros((nb, 0)), yy
            better = sse < best_sse
            best_sse = np.where(better, sse, best_sse)
            best_th[better] = th[better]
            best_set[better] = ci
        out = {}
        for j, e in enumerate(lin_e):
            out[e] = float(np.std(best_th[:, j]))
        if "state_delay" in effects:
            vals = np.array([cands[i].delay * self.dt for i in best_set])
            out["state_delay"] = max(float(np.std(vals)), self.dt / math.sqrt(12))
        if "sensor_lag" in effects:
            vals = np.array([cands[i].lag for i in best_set])
            out["sensor_lag"] = float(np.std(vals))
        return out, best_th

    def baseline(self) -> Fit:
        """The nominal model's fit (no effect)."""
        return self.fit(())

    def n_eff(self) -> float:
        """Effective number of independent held-out samples (residual autocorrelation), summed
        over the logs' GRF rows (the joint view's residual) and torque rows (per joint)."""
        total = 0.0
        for k, pt in enumerate(self.parts):
            first_held = np.flatnonzero(~pt.fit_blocks)[0] + (pt.block[0])
            held = pt.block >= first_held
            if pt.stance.any():
                v = self.views(0, k)
                total += _n_eff((v.grf - v.joint)[pt.stance & held])
            tv = self.torque_views(0, k)
            for j in range(2):
                if pt.tmask[j].any():
                    total += _n_eff((tv.measured[j] - tv.model[j])[pt.tmask[j] & held])
        return max(2.0, total)


def _n_eff(r: np.ndarray) -> float:
    if len(r) < 100:
        return float(max(len(r), 2))
    r = r - r.mean()
    var = float(np.dot(r, r))
    if var <= 0:
        return float(len(r))
    tau = 1.0
    for k in range(1, min(2000, len(r) // 4)):
        rho = float(np.dot(r[:-k], r[k:])) / var
        if rho < 0.05:
            break
        tau += 2 * rho
    return max(2.0, len(r) / tau)


@dataclass
class Decision:
    """The outcome of attribution."""

    selected: list[Fit]
    final: Fit
    baseline: Fit
    singles: list[Fit]
    pairs: list[Fit]
    steps: list[dict]
    n_eff: float
    confounded: dict[str, list[str]]


VIEW_GROUPS = (("joint", "momentum"), ("hip_torque", "knee_torque"))


def group_gains(att: Attributor, old: Fit, new: Fit) -> tuple[float, float]:
    """The best relative held-out MSE reduction and absolute RMSE reduction (N; torque views in
    N equivalents, as weighted) over the groups of views with rows. With GRF views only this is
    the gain on both views stacked."""
    best_rel, best_n = -math.inf, -math.inf
    for group in VIEW_GROUPS:
        vs = [v for v in group if v in old.heldout_mse_view and v in new.heldout_mse_view]
        if not vs:
            continue
        w = [att.weights[VIEWS.index(v)] for v in vs]
        mo = sum(wi * old.heldout_mse_view[v] for wi, v in zip(w, vs, strict=True)) / len(vs)
        mn = sum(wi * new.heldout_mse_view[v] for wi, v in zip(w, vs, strict=True)) / len(vs)
        if mo <= 0:
            continue
        best_rel = max(best_rel, 1.0 - mn / mo)
        best_n = max(best_n, math.sqrt(mo) - math.sqrt(max(mn, 0.0)))
    if best_rel == -math.inf:
        return 0.0, 0.0
    return best_rel, best_n


def criterion(n_eff: float, mse_new: float, mse_old: float, extra_params: int) -> float:
    """BIC-like held-out criterion; negative favours the larger model."""
    if mse_new <= 0 or mse_old <= 0:
        return -math.inf if mse_new < mse_old else math.inf
    return n_eff * math.log(mse_new / mse_old) + extra_params * math.log(n_eff)


def significant(f: Fit, name: str) -> bool:
    """|parameter - nominal| >= MIN_T sigma."""
    nominal = 1.0 if name == "torque_scale" else 0.0
    s = f.sigma.get(name, float("nan"))
    d = abs(f.params[name] - nominal)
    if not np.isfinite(s) or s <= 0:
        return d > 0
    return d >= MIN_T * s


def decide(att: Attributor, vocabulary: tuple[str, ...] = VOCABULARY, max_effects: int = 4, progress: bool = False) -> Decision:
    """Fit singles and pairs, then forward-select effects (see module docstring)."""
    base = att.baseline()
    n_eff = att.n_eff()
    it = vocabulary
    if progress:
        from tqdm import tqdm

        it = tqdm(vocabulary, desc="singles", leave=False)
    singles = [att.fit((e,)) for e in it]
    # Pairs among the four most promising singles and every pair of linear effects with gain.
    ranked = sorted(singles, key=lambda f: f.heldout_mse)
    top = [f.effects[0] for f in ranked[:5]]
    pairs = [att.fit(pair) for pair in itertools.combinations(top, 2)]
    confounded = _confounded(att, vocabulary)
    selected: list[str] = []
    current = base
    steps = []
    while len(selected) < max_effects:
        trials = []
        for e in vocabulary:
            if e in selected:
                continue
            # A confounded partner may enter only when the pair separates on this log: both
            # parameters significant under the bootstrap (collinear signatures inflate sigma).
            f = att.fit(tuple(selected + [e]))
            # Gains per group of views (GRF views, torque views): an effect that shows in one
            # kind of row only is not diluted by the other's; the criterion is on all rows.
            gain_rel, gain_n = group_gains(att, current, f)
            crit = criterion(n_eff, f.heldout_mse, current.heldout_mse, 1)
            # Material: a held-out gain of MIN_GAIN_N, or of MATERIAL_SHARE of the held-out MSE
            # (a small absolute gain on a residual near the noise floor: a state delay on slow
            # moves moves the GRF by hundredths of a newton, yet removes most of what is left).
            material = gain_n >= MIN_GAIN_N or gain_rel >= MATERIAL_SHARE
            ok = f.physical and gain_rel >= MIN_GAIN and material and crit < 0 and significant(f, e)
            ok = ok and all(significant(f, s) for s in selected)
            trials.append((f.heldout_mse, e, f, gain_rel, crit, ok))
        good = [t for t in trials if t[5]]
        best_any = min(trials, key=lambda t: t[0]) if trials else None
        if not good:
            if best_any is not None:
                steps.append({"added": None, "best_rejected": best_any[1], "gain_rel": best_any[3], "criterion": best_any[4], "physical": best_any[2].physical})
            break
        _, e, f, gain_rel, crit, _ = min(good, key=lambda t: t[0])
        steps.append({"added": e, "gain_rel": gain_rel, "criterion": crit})
        selected.append(e)
        current = f
    sel_fits = []
    for i in range(len(selected)):
        sel_fits.append(att.fit(tuple(selected[: i + 1])))
    return Decision(
        selected=sel_fits,
        final=current,
        baseline=base,
        singles=singles,
        pairs=pairs,
        steps=steps,
        n_eff=n_eff,
        confounded=confounded,
    )


def _confounded(att: Attributor, vocabulary: tuple[str, ...]) -> dict[str, list[str]]:
    """Linear effects whose stacked signatures are nearly collinear (|corr| > 0.97) on the log."""
    st = att.setting(0, 0.0)
    g = st.grams.sum(axis=(0, 1))
    out: dict[str, list[str]] = {}
    lin = [e for e in vocabulary if e in att.lin]
    for a, b in itertools.combinations(lin, 2):
        i, j = att.lin.index(a), att.lin.index(b)
        den = math.sqrt(g[i, i] * g[j, j])
        if den <= 0:
            continue
        c = g[i, j] / den  # uncentred correlation (the fit has no intercept)
        att.signature_corr[(a, b)] = float(c)
        if abs(c) > CONFOUND_CORR:
            out.setdefault(a, []).append(b)
            out.setdefault(b, []).append(a)
    return out


def predictions(att: Attributor, fit: Fit, k: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample GRF predictions of both GRF views of log ``k`` with a fit's effects applied,
    and the measured GRF at the same bandwidth: ``(joint, momentum, measured)`` (N)."""
    pv = view_predictions(att, fit, k)
    return pv["joint"][1], pv["momentum"][1], pv["joint"][0]


def view_predictions(att: Attributor, fit: Fit, k: int = 0) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per view of log ``k``: ``(measured, predicted)`` per sample with a fit's effects applied
    (GRF views in N, torque views in N m), at the analysis bandwidth."""
    delay, lag = fit.setting
    x, y, meas = att.design_log(k, delay, lag)
    idx = [att.lin.index(e) for e in fit.effects if e in att.lin]
    r = y - (x[:, :, idx] @ fit.theta if idx else 0.0)
    return {vn: (meas[:, i], meas[:, i] - r[:, i]) for i, vn in enumerate(VIEWS)}
