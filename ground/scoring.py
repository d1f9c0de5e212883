"""Scoring of a run from its telemetry: ISE, IAE, maximum error, divergence, clearance, saturation.

Pure functions over the sample arrays of `l1quad.telemetry` (rows = control steps, columns = schema fields).
Definitions (docs/results.md): e_p(t_k) = p(t_k) - p_d(t_k) at every control step k of the run;
ISE = sum_k |e_p|^2 T_s and IAE = sum_k |e_p| T_s (rectangle rule at the control rate, the paper's T_s).
A run diverges at the first step where the tilt exceeds `diverge_tilt_deg` or |e_p| exceeds `diverge_error_m`,
or when the simulator stopped on a non-finite state. `max_error_m` is the largest |e_p| of the run (on the circle,
the 7.07 m initial offset); `max_error_after_transient_m` the largest from `transient_s` on, which measures the
tracking rather than the start.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from l1quad.config import param
from l1quad.telemetry import CONTROL_INDEX as CI, TRUTH_INDEX as TI


@dataclass(frozen=True)
class ScoringConfig:
    """Divergence criteria."""
    diverge_tilt_deg: float = param(90.0, 1.0, 180.0, "deg", "tilt beyond which the run counts as lost")
    diverge_error_m: float = param(20.0, 0.1, 1e6, "m", "position error beyond which the run counts as lost")
    transient_s: float = param(10.0, 0.0, 1e6, "s", "start of max_error_after_transient_m: the initial transient "
                               "(the circle's 7.07 m initial offset decays within 5 s with every law) is left out")


def join(truth: np.ndarray, control: np.ndarray):
    """Rows of truth and control with the same time_usec, in time order: (truth_rows, control_rows).

    A truth row between the first and the last control sample that has no control sample of its own (the
    autopilot never saw that step: its sensor bundle was lost on an impaired simulator link, `l1quad.faults`)
    gets a control row interpolated linearly in time between its neighbours, so that every step of the vehicle
    is scored; truth rows outside the span of the control samples (bundles still in flight at the end) are left
    out. Without gaps the rows are exactly the common ones (the arrays themselves when both hold the same steps
    in increasing order, the common case)."""
    if len(truth) == 0 or len(control) == 0:
        return truth[:0], control[:0]
    tt = truth[:, 0].astype(np.int64)
    tc = control[:, 0].astype(np.int64)
    if len(tt) == len(tc) and np.array_equal(tt, tc) and bool(np.all(tt[1:] > tt[:-1])):
        return truth, control  # what the intersection below returns then, without its sorts
    common, it, ic = np.intersect1d(tt, tc, assume_unique=False, return_indices=True)
    inside = np.unique(tt[(tt >= common[0]) & (tt <= common[-1])]) if len(common) else common
    if len(inside) == len(common):
        return truth[it], control[ic]
    _, it = np.unique(tt, return_index=True)
    t = truth[it[np.isin(tt[it], inside)]]
    c = control[ic]
    cols = [np.interp(t[:, 0], c[:, 0], c[:, j]) for j in range(c.shape[1])]
    return t, np.stack(cols, axis=1)


def _interpolated(t: np.ndarray, control: np.ndarray) -> int:
    """How many joined rows t have no control sample of their own (none when t holds control's very steps)."""
    tt = t[:, 0].astype(np.int64)
    tc = control[:, 0].astype(np.int64)
    if len(tt) == len(tc) and np.array_equal(tt, tc):
        return 0
    return len(tt) - int(np.isin(tt, tc).sum())


def tilt_deg(truth: np.ndarray) -> np.ndarray:
    """Angle between body up and world up (deg) per row."""
    return _tilt(truth[:, TI["quat_x"]], truth[:, TI["quat_y"]])


def error_norm(pos: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """|pos - ref| per row of (m, 3) arrays: `np.linalg.norm(pos - ref, axis=1)`'s operations column by column
    (its sum over a row adds left to right: (x^2 + y^2) + z^2; tests/test_scoring.py), without its slow reduction
    over three columns."""
    dx, dy, dz = (pos[:, j] - ref[:, j] for j in range(3))
    return np.sqrt((dx * dx + dy * dy) + dz * dz)


def _tilt(qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    cos_tilt = np.clip(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0)
    return np.degrees(np.arccos(cos_tilt))


def _max_from(err: np.ndarray, time_s: np.ndarray, t0_s: float):
    """The largest finite error at or after t0_s (s), or None when no step is that late (or none is finite)."""
    e = err[(time_s >= t0_s) & np.isfinite(err)]
    return float(np.max(e)) if len(e) else None


def score(truth: np.ndarray, control: np.ndarray, ts_s: float, cfg: ScoringConfig = ScoringConfig(),
          obstacles=(), fault_time_s: float | None = None, goal_m=None, sim_status: str = "done") -> dict:
    """Metrics of one run from its joined telemetry (see module docstring)."""
    t, c = join(truth, control)
    n = len(t)
    if n == 0:
        out = {"samples": 0, "transient_s": cfg.transient_s}
        out.update(ise=None, iae=None, max_error_m=None, max_error_after_transient_m=None, diverged=True,
                   diverged_at_s=None)
        return out
    p, r = TI["pos_m_x"], CI["ref_pos_m_x"]  # (interpolated: steps whose bundle an impaired link lost)
    return score_steps(t[:, 0], t[:, p:p + 3], c[:, r:r + 3], t[:, TI["quat_x"]], t[:, TI["quat_y"]],
                       c[:, CI["saturated_rotors"]], ts_s, cfg, obstacles=obstacles, fault_time_s=fault_time_s,
                       goal_m=goal_m, sim_status=sim_status, interpolated=_interpolated(t, control))


def score_steps(time_us, pos, ref, quat_x, quat_y, saturated, ts_s: float, cfg: ScoringConfig = ScoringConfig(),
                obstacles=(), fault_time_s: float | None = None, goal_m=None, sim_status: str = "done",
                interpolated: int = 0) -> dict:
    """`score`'s metrics from the joined steps' columns (m >= 1 rows, any strides): times (us, float), position
    and reference (m, 3) in m, the quaternion's x and y, the saturated rotors; `interpolated` of them had no
    control sample. The same operations as `score`, so the same bits (a sweep passes its recorder's columns)."""
    out = {"samples": len(time_us), "transient_s": cfg.transient_s, "interpolated_samples": interpolated}
    time_s = time_us * 1e-6
    err = error_norm(pos, ref)
    tilt = _tilt(quat_x, quat_y)
    bad = (tilt > cfg.diverge_tilt_deg) | (err > cfg.diverge_error_m) | ~np.isfinite(err)
    first = int(np.argmax(bad)) if bad.any() else None
    diverged = first is not None or sim_status == "diverged"
    finite = np.isfinite(err)
    out.update(
        ise=float(np.sum(err[finite] ** 2) * ts_s),
        iae=float(np.sum(err[finite]) * ts_s),
        max_error_m=float(np.max(err[finite])) if finite.any() else None,
        max_error_after_transient_m=_max_from(err, time_s, cfg.transient_s),
        diverged=bool(diverged),
        diverged_at_s=float(time_s[first]) if first is not None else (float(time_s[-1]) if diverged else None),
        max_tilt_deg=float(np.nanmax(tilt)),
        rotor_saturation_pct=float(100.0 * np.mean(saturated > 0)),
        final_error_m=float(err[-1]),
    )
    out.update(_places(pos, obstacles, goal_m))
    out["max_error_after_fault_m"] = _max_from(err, time_s, fault_time_s) if fault_time_s is not None else None
    return out


def _places(pos, obstacles, goal_m) -> dict:
    """Clearance and collision with the obstacles, the last position's distance to the goal."""
    out = {"min_obstacle_distance_m": None, "collided": False}
    if obstacles:
        dmin = math.inf
        collided = False
        for centre, radius in obstacles:
            d = np.linalg.norm(pos - np.asarray(centre, dtype=float), axis=1)
            dmin = min(dmin, float(np.nanmin(d)))
            collided = collided or bool(np.any(d < radius))
        out.update(min_obstacle_distance_m=dmin, collided=collided)
    out["final_goal_distance_m"] = (float(np.linalg.norm(pos[-1] - np.asarray(goal_m, dtype=float)))
                                    if goal_m is not None else None)
    return out
