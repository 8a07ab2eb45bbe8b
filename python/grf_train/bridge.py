"""The Sim2Real bridge recipe: windows of stage-1 outputs -> measured GRF.

Input design: the network sees the current stage-1 value ``x(t)`` and the offsets
``x(t - k I) - x(t)`` of the older samples, each normalised over the training rows. That is a
linear map of the plain window, so it is folded into the first layer on export and the file
keeps the plain window input of ``docs/weights-format.md``. Several seeds are trained and
averaged exactly by one block-diagonal network (``models.ensemble``).

Linear skip (``skip="linear"``, the default): a least-squares line ``g ~ a x(t) + b`` is fitted
on the training rows and the networks learn only the residual. On export the line is folded
into the network exactly: two extra units per hidden layer carry ``z`` and ``-z`` through the
activation, since ``swish(z) - swish(-z) = z`` (likewise ``relu``; ``identity`` gives ``2 z``),
so the file stays a plain MLP for grf-infer (``tanh``/``softsign`` cannot carry it exactly and
are refused with the skip).

Splits are by time: contiguous parts cut in rest periods (train / test, optionally a
validation part for early stopping before the test part), plus a random row split for
comparison with the paper (which leaks neighbouring windows between its parts). By default the
fixed one-cycle schedule runs to its end without early stopping: on short real sessions the
rows an early-stopping part costs are worth more than the early stopping.

Recipe choices are made on a validation part cut from the training region (models trained on
the rows before it), never on the test part, and a difference counts only beyond the spread the
seeds alone give (:func:`seed_spread`). The choices:

- linear skip, batch 256, and leaving out the oldest rows (before a rest near 15 %: the first
  motions of a session mislead the later ones);
- input window 40 samples 5 ms apart (195 ms) rather than the paper's 20 x 20 ms (380 ms);
- members of 6 layers of 8 swish units, 8 members averaged: averaging lowers only the variance
  part of the error, and eight members of at most 8 units run one per SIMD lane in grf-infer
  (``grf_infer::lanes``), so they cost about what four do; more than eight leave the lanes;
- drift (``drift = "thermal"``, :mod:`grf_train.drift`): the measured force falls against
  stage 1 over a session (:func:`rest_drift`), which no window of a few hundred ms can see. A
  first-order thermal state of the squared stage-1 estimate (the copper model ``I^2 R``, from
  a cold start at the first row, time constant ``drift_tau_s``) carries a correction
  ``theta (gain (x - centre) + offset)`` fitted with the skip line; the networks learn what
  both leave; grf-infer runs the state (``bridge.drift``). The squared stage-1 estimate drives
  it, not the squared joint torques, because it is what a two-column log holds and on the
  robot it is already computed. A negative gain is what a torque constant falling with
  temperature gives.

The measurements behind each choice, and the alternatives that did not help, are in
CHANGELOG.md ("The bridge recipe's choices").
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch

from grf_train import drift as thermal
from grf_train.data import bridge_windows, rest_cut
from grf_train.metrics import scores
from grf_train.models import ACTIVATIONS, MLP, ensemble, fold_input_transform
from grf_train.pool import worker_pool
from grf_train.training import TrainConfig, fit, predict


@dataclass
class BridgeRecipe:
    """Everything that defines a bridge training run (times in ms, learning rate per step)."""

    count: int = 40  # the paper's window is 20 x 20 ms: --count 20 --interval 20
    interval_ms: int = 5
    hidden: tuple[int, ...] = (8, 8, 8, 8, 8, 8)
    activation: str = "swish"
    design: str = "offsets"  # offsets | raw
    epochs: int = 30
    lr: float = 1e-2
    weight_decay: float = 1e-2
    batch: int = 256
    schedule: str = "onecycle"
    ensemble: int = 8  # members averaged (see the module doc: ensemble size)
    validation: bool = False  # hold out a contiguous part for early stopping (costs data)
    skip: str = "linear"  # linear | none: learn the residual of g ~ a x(t) + b
    drop_head: float = 0.15  # leave out the rows before a rest near this fraction (0: none)
    seed: int = 0
    # Stance gate (bridge.stance_min, see gate()): N, None for no gate, or "auto" for
    # STANCE_AUTO_FRACTION of the training part's median stage-1 value (stance_gate()).
    stance_min: float | str | None = "auto"
    # Slow drift (grf_train.drift): "thermal" fits a first-order thermal state's correction
    # with the skip line; "none" leaves it out. See the module doc: drift.
    drift: str = "thermal"
    drift_tau_s: float = 30.0  # the thermal state's time constant, s

    def check(self) -> BridgeRecipe:
        """Raise ValueError naming the first setting out of its range; return the recipe."""
        finite = math.isfinite
        for ok, what in (
            (self.count >= 1, f"count {self.count}: at least 1 sample"),
            (self.interval_ms >= 1, f"interval {self.interval_ms} ms: at least 1 ms"),
            (len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
             f"hidden {list(self.hidden)}: at least one layer, every width at least 1"),
            (self.activation in ACTIVATIONS,
             f"activation {self.activation!r}: one of {sorted(ACTIVATIONS)}"),
            (self.design in ("offsets", "raw"), f"design {self.design!r}: offsets | raw"),
            (self.epochs >= 1, f"epochs {self.epochs}: at least 1"),
            (self.batch >= 1, f"batch {self.batch}: at least 1"),
            (self.ensemble >= 1, f"ensemble {self.ensemble}: at least 1 member"),
            (finite(self.lr) and self.lr > 0, f"learning rate {self.lr}: positive"),
            (finite(self.weight_decay) and self.weight_decay >= 0,
             f"weight decay {self.weight_decay}: zero or positive"),
            (self.skip in ("linear", "none"), f"skip {self.skip!r}: linear | none"),
            (0 <= self.drop_head < 1, f"drop_head {self.drop_head}: a fraction in [0, 1)"),
            (self.drift in ("thermal", "none"), f"drift {self.drift!r}: thermal | none"),
            (finite(self.drift_tau_s) and self.drift_tau_s > 0,
             f"drift_tau_s {self.drift_tau_s}: a positive time constant (s)"),
            (self.drift == "none" or self.skip == "linear",
             "drift thermal: needs skip linear (the correction is fitted with its line)"),
        ):
            if not ok:
                raise ValueError(f"bridge recipe: {what}")
        return self

    def to_dict(self) -> dict:
        """Plain dict for metrics files."""
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def design_matrix(count: int, design: str) -> np.ndarray:
    """``[count, count]`` map from the raw window (oldest first) to the network features."""
    if design == "raw":
        return np.eye(count)
    if design != "offsets":
        raise ValueError(f"unknown input design {design!r}: offsets | raw")
    m = np.zeros((count, count))
    m[0, count - 1] = 1.0  # x(t)
    for k in range(1, count):
        m[k, k - 1] = 1.0  # x(t - (count - k) I) - x(t)
        m[k, count - 1] = -1.0
    return m


def windows(x: np.ndarray, y: np.ndarray, segments: list[tuple[int, int]], count: int,
            interval: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Windows and targets from each ``(start, stop)`` row range; windows never cross ranges.

    Returns ``(windows [m, count], targets [m], target_rows [m])``.
    """
    span = (count - 1) * interval
    ws, ts, rows = [], [], []
    for a, b in segments:
        if b - a <= span:
            continue
        ws.append(bridge_windows(x[a:b], count, interval))
        ts.append(y[a + span:b])
        rows.append(np.arange(a + span, b))
    if not ws:
        return np.empty((0, count)), np.empty(0), np.empty(0, dtype=np.int64)
    return np.concatenate(ws), np.concatenate(ts), np.concatenate(rows)


def contiguous_cuts(x: np.ndarray, val_at: float = 0.63, test_at: float = 0.78
                    ) -> tuple[int, int]:
    """Two cut rows in rest periods near the given fractions: train | validation | test."""
    n = len(x)
    c1 = rest_cut(x, int(val_at * n))
    c2 = rest_cut(x, int(test_at * n))
    if not 0 < c1 < c2 < n:
        c1, c2 = int(val_at * n), int(test_at * n)
    return c1, c2


def head_cut(x: np.ndarray, fraction: float, limit: int) -> int:
    """First training row: a rest near ``fraction`` of the rows (0 for ``fraction <= 0``).

    Falls back to 0 when the cut would not leave training rows before ``limit``.
    """
    if fraction <= 0:
        return 0
    h = rest_cut(x, int(fraction * len(x)))
    return h if 0 < h < limit else 0


#: ``stance_min = "auto"``: the gate is this fraction of the median stage-1 value the bridge is
#: trained on (4.6 N on the real head), so it scales with the robot's weight: far below any
#: stance force, far above a floored flight estimate.
STANCE_AUTO_FRACTION = 0.1


def stance_gate(setting: float | str | None, stage1: np.ndarray) -> float | None:
    """The stance gate (N, or None) a recipe's ``stance_min`` gives on training stage-1 values:
    ``"auto"`` is :data:`STANCE_AUTO_FRACTION` of their median (no gate when that is not
    positive), a number or None is taken as it is."""
    if setting != "auto":
        if isinstance(setting, str):
            raise ValueError(f"stance_min {setting!r}: a force in N, 'auto' or None")
        return setting
    med = float(np.median(stage1)) if len(stage1) else 0.0
    return round(STANCE_AUTO_FRACTION * med, 3) if med > 0 else None


def _train_member(args: tuple) -> tuple[dict, dict]:
    """One seed: returns (raw-input model state + arch, history). Runs in a worker process."""
    w_tr, t_tr, w_va, t_va, recipe_d, seed, line = args
    torch.set_num_threads(1)
    t_tr = t_tr - apply_line(line, w_tr)
    t_va = t_va - apply_line(line, w_va) if len(w_va) else t_va
    recipe = BridgeRecipe(**{**recipe_d, "hidden": tuple(recipe_d["hidden"])})
    mat = design_matrix(recipe.count, recipe.design)
    xtr = torch.tensor(w_tr @ mat.T, dtype=torch.float32)
    ytr = torch.tensor(t_tr, dtype=torch.float32)
    xva = torch.tensor(w_va @ mat.T, dtype=torch.float32) if len(w_va) else None
    yva = torch.tensor(t_va, dtype=torch.float32) if len(t_va) else None
    torch.manual_seed(seed)
    model = MLP(recipe.count, list(recipe.hidden), recipe.activation)
    model.set_normalisation(xtr, ytr)
    cfg = TrainConfig(epochs=recipe.epochs, lr=recipe.lr, weight_decay=recipe.weight_decay,
                      batch=recipe.batch, adaptive=False, schedule=recipe.schedule, seed=seed)
    hist = fit(model, xtr, ytr, xva, yva, cfg, progress=False)
    raw = fold_input_transform(model, torch.tensor(mat, dtype=torch.float32))
    return {"state": raw.state_dict(), "hidden": raw.hidden}, hist.to_dict()


def drift_ref(stage1: np.ndarray) -> float:
    """The thermal state's reference force (``ThermalDrift.ref_n``): the median stage-1 value
    of the training part, N (so the state settles near 1 in stance)."""
    med = float(np.median(stage1)) if len(stage1) else 0.0
    return round(med, 3) if med > 0 else 1.0


def drift_state(x: np.ndarray, recipe: BridgeRecipe, ref_n: float) -> np.ndarray | None:
    """The thermal state after each row of the whole stage-1 series ``x`` (from a cold start at
    its first row, as grf-infer runs it), or None for ``drift = "none"``."""
    if recipe.drift == "none":
        return None
    return thermal.thermal_state(x, recipe.drift_tau_s, ref_n)


def train_bridge(w_tr: np.ndarray, t_tr: np.ndarray, w_va: np.ndarray, t_va: np.ndarray,
                 recipe: BridgeRecipe, jobs: int = 1, progress: object = None,
                 theta: tuple[np.ndarray, np.ndarray] | None = None, ref_n: float = 1.0
                 ) -> tuple[MLP, list[dict], float]:
    """Train ``recipe.ensemble`` seeds and fold them into one raw-window network.

    Returns ``(model, member histories, wall seconds)``. ``jobs > 1`` trains seeds in parallel
    worker processes. ``progress`` is an optional tqdm bar advanced once per member. With
    ``recipe.drift = "thermal"``, ``theta`` holds the thermal state at the training and
    validation windows' target rows (:func:`drift_state`; ``ref_n`` the reference it was
    computed with): the correction is fitted with the skip line, the networks learn what both
    leave, and the model carries it as ``model.drift`` (applied by :func:`evaluate_windows`
    and grf-infer, not by ``model(...)``).
    """
    t0 = time.perf_counter()
    recipe.check()
    if recipe.skip == "linear":
        path_gain(recipe.activation)  # refuse an activation that cannot carry the line early
    if recipe.drift != "none" and theta is None:
        raise ValueError(f"bridge recipe drift {recipe.drift!r}: give the thermal state of the "
                         "windows (bridge.drift_state), or drift none")
    gate_n = stance_gate(recipe.stance_min, w_tr[:, -1])
    th_tr, th_va = theta if theta is not None else (np.zeros(len(w_tr)), np.zeros(len(w_va)))
    keep_tr = in_stance_mask(w_tr, gate_n)
    keep_va = in_stance_mask(w_va, gate_n)
    w_tr, t_tr, th_tr = w_tr[keep_tr], t_tr[keep_tr], th_tr[keep_tr]
    w_va, t_va, th_va = w_va[keep_va], t_va[keep_va], th_va[keep_va]
    if len(w_tr) == 0:
        raise ValueError(f"no training window is in stance: each holds a stage-1 value below "
                         f"the stance gate ({gate_n} N)")
    drift = None
    if recipe.drift == "thermal":
        drift, line = thermal.fit(th_tr, w_tr[:, -1], t_tr, recipe.drift_tau_s, ref_n)
        t_tr = t_tr - drift.correction(th_tr, w_tr[:, -1])
        if len(w_va):
            t_va = t_va - drift.correction(th_va, w_va[:, -1])
    else:
        line = fit_line(w_tr, t_tr) if recipe.skip == "linear" else (0.0, 0.0)
    seeds = [recipe.seed + k for k in range(recipe.ensemble)]
    tasks = [(w_tr, t_tr, w_va, t_va, recipe.to_dict(), s, line) for s in seeds]
    results: list[tuple[dict, dict]] = []
    if jobs > 1 and len(tasks) > 1:
        with worker_pool(min(jobs, len(tasks))) as pool:
            for r in pool.map(_train_member, tasks):
                results.append(r)
                if progress is not None:
                    progress.update(1)
    else:
        for task in tasks:
            results.append(_train_member(task))
            if progress is not None:
                progress.update(1)
    members = []
    for state, _ in results:
        m = MLP(recipe.count, state["hidden"], recipe.activation)
        m.load_state_dict(state["state"])
        members.append(m)
    model = members[0] if len(members) == 1 else ensemble(members)
    if recipe.skip == "linear":
        model = add_linear_skip(model, line, float(np.mean(apply_line(line, w_tr))))
    model.drift = drift
    return model.eval(), [h for _, h in results], time.perf_counter() - t0


def fit_line(w: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Least-squares ``(a, b)`` of ``t ~ a x(t) + b`` on windows ``w`` (current value last)."""
    a_mat = np.c_[w[:, -1], np.ones(len(w))]
    coef, *_ = np.linalg.lstsq(a_mat, t, rcond=None)
    return float(coef[0]), float(coef[1])


def apply_line(line: tuple[float, float], w: np.ndarray) -> np.ndarray:
    """``a x(t) + b`` for windows ``w`` (N)."""
    if len(w) == 0:
        return np.empty(0)
    return line[0] * w[:, -1] + line[1]


def path_gain(activation: str) -> float:
    """``c`` with ``act(z) - act(-z) = c z`` exactly; ``ValueError`` when no such ``c`` exists."""
    gains = {"swish": 1.0, "relu": 1.0, "identity": 2.0}
    if activation not in gains:
        raise ValueError(f"the linear skip cannot pass exactly through {activation!r} layers: "
                         "use swish, relu or identity, or skip none")
    return gains[activation]


def add_linear_skip(model: MLP, line: tuple[float, float], centre: float = 0.0) -> MLP:
    """A network computing ``model(r) + a r[-1] + b`` exactly on raw windows ``r``.

    Two units per hidden layer carry ``z = (a x(t) + b - centre) / out_std`` and ``-z``; the
    next layer recovers ``z`` as ``(act(z) - act(-z)) / c`` (:func:`path_gain`). ``centre``
    (the line's training mean) keeps ``z`` near zero; it is added back in the output bias.
    """
    if not model.hidden:
        raise ValueError("the linear skip needs at least one hidden layer")
    c = path_gain(model.activation_name)
    a, b = line
    out = MLP(model.n_in, [h + 2 for h in model.hidden], model.activation_name)
    s_out = float(model.out_std.item())
    last = len(model.layers) - 1
    with torch.no_grad():
        out.in_mean.copy_(model.in_mean)
        out.in_std.copy_(model.in_std)
        out.out_mean.copy_(model.out_mean)
        out.out_std.copy_(model.out_std)
        for layer in out.layers:
            layer.weight.zero_()
            layer.bias.zero_()
        for li, (src, dst) in enumerate(zip(model.layers, out.layers, strict=True)):
            rows, cols = src.weight.shape
            dst.weight[:rows, :cols] = src.weight
            dst.bias[:rows] = src.bias
            if li == 0:
                # z on normalised inputs: a (xn s + m) + b - centre, over out_std
                u = torch.zeros(model.n_in)
                u[-1] = a * model.in_std[-1] / s_out
                v = (a * model.in_mean[-1] + b - centre) / s_out
                dst.weight[rows] = u
                dst.weight[rows + 1] = -u
                dst.bias[rows] = v
                dst.bias[rows + 1] = -v
            elif li < last:
                dst.weight[rows, cols] = 1.0 / c
                dst.weight[rows, cols + 1] = -1.0 / c
                dst.weight[rows + 1, cols] = -1.0 / c
                dst.weight[rows + 1, cols + 1] = 1.0 / c
            else:
                dst.weight[0, cols] = 1.0 / c
                dst.weight[0, cols + 1] = -1.0 / c
                dst.bias[0] += centre / s_out
    return out


def in_stance_mask(w: np.ndarray, stance_min: float | None) -> np.ndarray:
    """Which windows :func:`in_stance` keeps."""
    if stance_min is None or len(w) == 0:
        return np.ones(len(w), dtype=bool)
    return w.min(axis=1) >= stance_min


def in_stance(w: np.ndarray, t: np.ndarray, stance_min: float | None
              ) -> tuple[np.ndarray, np.ndarray]:
    """The windows (and their targets) whose every stage-1 value is at least ``stance_min``,
    N: the ones a gated bridge answers, so the only ones it is trained on."""
    if stance_min is None or len(w) == 0:
        return w, t
    keep = w.min(axis=1) >= stance_min
    return w[keep], t[keep]


def gate(p: np.ndarray, w: np.ndarray, stance_min: float | None) -> np.ndarray:
    """The deployed two-stage estimate: the bridge's predictions ``p`` where its window ``w``
    is in stance, the newest stage-1 value where a value in it is below ``stance_min`` (N;
    flight, or a window reaching back into one). grf-infer applies the same rule
    (``bridge.stance_min``)."""
    if stance_min is None or len(w) == 0:
        return p
    return np.where(w.min(axis=1) < stance_min, w[:, -1], p)


def evaluate_windows(model: MLP, w: np.ndarray, t: np.ndarray,
                     stance_min: float | None = None, theta: np.ndarray | None = None
                     ) -> tuple[dict, np.ndarray]:
    """Scores and predictions of a raw-window bridge on windows ``w`` against targets ``t``,
    gated at ``stance_min`` (N, see :func:`gate`), with the model's drift correction at the
    windows' thermal states ``theta`` where the gate is open (required when it has one)."""
    p = predict(model, torch.tensor(w, dtype=torch.float32))
    d = getattr(model, "drift", None)
    if d is not None and len(w):
        if theta is None:
            raise ValueError("the bridge carries a drift correction: give the windows' "
                             "thermal states")
        p = p + d.correction(theta, w[:, -1])
    p = gate(p, w, stance_min)
    return scores(p, t), p


def random_split(n: int, seed: int, fractions: tuple[float, float] = (0.8, 0.1)
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random row indices for train / validation / test (the paper-style split)."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    a = int(fractions[0] * n)
    b = int((fractions[0] + fractions[1]) * n)
    return perm[:a], perm[a:b], perm[b:]


def seed_spread(x: np.ndarray, y: np.ndarray, recipe: BridgeRecipe, members: int = 16,
                group: int | None = None, first_seed: int = 100, jobs: int = 1) -> dict:
    """How much the contiguous test MSE moves with the seeds alone (N^2).

    Trains ``members`` single networks of ``recipe`` (seeds ``first_seed``...) on the contiguous
    training part (the same cuts as ``train-bridge``, no validation part) and scores on the test
    part: each single network, disjoint averages of ``group`` of them (default
    ``recipe.ensemble``, the deployed ensemble's size), and the average of all. Returns those
    MSEs and the wall time.
    """
    t0 = time.perf_counter()
    group = recipe.ensemble if group is None else group
    c1, c2 = contiguous_cuts(x)
    h0 = head_cut(x, recipe.drop_head, c1)
    w_tr, t_tr, _ = windows(x, y, [(h0, c2)], recipe.count, recipe.interval_ms)
    w_te, t_te, _ = windows(x, y, [(c2, len(x))], recipe.count, recipe.interval_ms)
    if len(w_tr) == 0 or len(w_te) == 0:
        raise ValueError("too few rows for a contiguous train and test part")
    recipe = replace(recipe, stance_min=stance_gate(recipe.stance_min, x[h0:c2]))
    ref_n = drift_ref(x[h0:c2])
    theta = drift_state(x, recipe, ref_n)
    r_tr = windows(x, y, [(h0, c2)], recipe.count, recipe.interval_ms)[2]
    r_te = windows(x, y, [(c2, len(x))], recipe.count, recipe.interval_ms)[2]
    th = None if theta is None else (theta[r_tr], theta[r_tr[:0]])
    preds = []
    for k in range(members):
        single = replace(recipe, ensemble=1, seed=first_seed + k)
        model, _, _ = train_bridge(w_tr, t_tr, w_te[:0], t_te[:0], single, jobs, theta=th,
                                   ref_n=ref_n)
        preds.append(evaluate_windows(model, w_te, t_te, recipe.stance_min,
                                      None if theta is None else theta[r_te])[1])
    p = np.asarray(preds)

    def mse(q: np.ndarray) -> float:
        return float(np.mean((q - t_te) ** 2))

    groups = [mse(p[i:i + group].mean(axis=0)) for i in range(0, members - group + 1, group)]
    return {"members": members, "group": group, "single": [mse(q) for q in p],
            "groups": groups, "all": mse(p.mean(axis=0)), "seconds": time.perf_counter() - t0}


def rest_drift(x: np.ndarray, y: np.ndarray, flat_ms: int = 300, flat_n: float = 0.5,
               min_ms: int = 200) -> dict:
    """The measured force at rest against the stage-1 rest level, over time.

    Rests: rows where the stage-1 value has moved less than ``flat_n`` N over the last
    ``flat_ms`` rows, in runs of at least ``min_ms`` rows (1 kHz). A line ``y = a x + b`` through
    the rest means leaves a residual per rest; its trend over time (least-squares slope, N/s,
    and Spearman's rank correlation with its p-value) shows a drift that no window of stage-1
    outputs can see. Returns ``{"times_s", "residuals_n", "slope_n_per_s", "spearman",
    "p_value", "line"}``.
    """
    from numpy.lib.stride_tricks import sliding_window_view
    from scipy.stats import spearmanr

    if len(x) <= flat_ms:
        raise ValueError(f"{len(x)} rows: too few to find rests of {flat_ms} ms")
    v = sliding_window_view(x, flat_ms)
    rest = np.zeros(len(x), dtype=bool)
    rest[flat_ms - 1:] = (v.max(axis=1) - v.min(axis=1)) < flat_n
    edges = np.diff(np.concatenate([[0], rest.astype(np.int8), [0]]))
    spans = [(a, b) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1),
                                    strict=True) if b - a >= min_ms]
    if len(spans) < 3:
        raise ValueError(f"{len(spans)} rests found: too few for a trend")
    t = np.array([a / 1000.0 for a, _ in spans])
    xm = np.array([x[a:b].mean() for a, b in spans])
    ym = np.array([y[a:b].mean() for a, b in spans])
    a_, b_ = np.polyfit(xm, ym, 1)
    res = ym - (a_ * xm + b_)
    rho, p = spearmanr(t, res)
    return {"times_s": t.tolist(), "residuals_n": res.tolist(),
            "slope_n_per_s": float(np.polyfit(t, res, 1)[0]), "spearman": float(rho),
            "p_value": float(p), "line": [float(a_), float(b_)]}
