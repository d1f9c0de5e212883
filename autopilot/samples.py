"""The autopilot's control samples: a vehicle's `l1quad.telemetry.CONTROL_FIELDS` sample of its last step, as
compiled kernels over the batch's arrays (`autopilot.flight.Autopilot`'s reference R, diagnostics D, rotor speeds W
and the law's arming): the telemetry's rows, a recording's columns (`ground.campaign.batch.Recorder`) and the flight
log's row (`autopilot.flightlog`)."""
from __future__ import annotations

from numba import njit

from l1quad.telemetry import CONTROL_SAMPLE
from autopilot.laws import control as ctl

# the control sample's fields (`l1quad.telemetry.CONTROL_SAMPLE`): the reference, the law's diagnostics, the commands
S_REF, S_DIAG, S_CMD, S_CONTROLLER, S_ARMED = CONTROL_SAMPLE.offsets(
    "ref_pos_m", "err_pos_m", "rotor_cmd_radps", "controller", "armed")
S_SIZE = CONTROL_SAMPLE.size


@njit(cache=True)
def _control_sample(i, t, R, D, W, armed, code, o):
    """Vehicle i's `l1quad.telemetry.CONTROL_FIELDS` sample of its last step at time t into o."""
    o[0] = t
    for c in range(9):
        o[S_REF + c] = R[i, c]
    for c in range(ctl.ND):
        o[S_DIAG + c] = D[i, c]
    for c in range(4):
        o[S_CMD + c] = W[i, c] if armed else 0.0
    o[S_CONTROLLER] = code
    o[S_ARMED] = 1.0 if armed else 0.0


@njit(cache=True)
def _control_samples(rows, times, R, D, W, armed, code, out):
    """`l1quad.telemetry.CONTROL_FIELDS` rows of the last steps of `rows` into out (armed[i]: vehicle i's law)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        _control_sample(i, times[j], R, D, W, armed[i], code, out[j])


@njit(cache=True, inline="always")
def _control_value(i, t, R, D, W, armed, code, c):
    """Column c of vehicle i's `_control_sample` (the same value, without the others)."""
    if c == 0:
        return float(t)
    if c < S_DIAG:
        return R[i, c - S_REF]
    if c < S_CMD:
        return D[i, c - S_DIAG]
    if c < S_CONTROLLER:
        return W[i, c - S_CMD] if armed else 0.0
    if c == S_CONTROLLER:
        return float(code)
    return 1.0 if armed else 0.0


@njit(cache=True)
def _control_columns(rows, times, R, D, W, armed, code, cols, ts_us, control, present):
    """Columns `cols` of the control samples of `rows` into control[times[j] // ts_us, rows[j]], present there."""
    for j in range(rows.shape[0]):
        i = rows[j]
        k = times[j] // ts_us
        for c in range(cols.shape[0]):
            control[k, i, c] = _control_value(i, times[j], R, D, W, armed[i], code, cols[c])
        present[k, i] = True


@njit(cache=True)
def _log_row(i, t, R, D, W, E, valid, armed, code, out):
    """Vehicle i's `l1quad.ulog.ROW_FIELDS` row of its last step at time t into out: its CONTROL_FIELDS sample,
    then its estimate and whether it had a position."""
    _control_sample(i, t, R, D, W, armed, code, out)
    for c in range(12):
        out[S_SIZE + c] = E[i, c]
    out[S_SIZE + 12] = 1.0 if valid[i] else 0.0
