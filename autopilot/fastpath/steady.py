"""The autopilot step's fast path: the vehicles of a batch in a steady flight, stepped together.

A vehicle is steady when its step would change nothing of its commander, failsafes, payload and ground phase but
the measurement they keep, the battery's charge, its tilt detector and the reference: armed and flying (ground
phase FLIGHT, the land detector idle) a timed reference shared with others
(`autopilot.navigator.trajectory.SharedReferences`, which never looks at the vehicle), no failsafe active or near
its trigger, no pending mission event, an idle payload. The tilt detector is the exception among the failsafes: a
vehicle tilted beyond `FD_FAIL_TILT` stays while the detector counts and after it tripped (its counting is stepped
in the kernel); only the step that trips it, which says so, is a per-vehicle step. The vehicles that fly one shared
reference in one mode with one configuration form a group: the group's reference is sampled once and its checks
made once (`FastPath.groups`), the per-vehicle ones (the estimate's age and position, the tilt, the battery's
drain) in one compiled kernel over the batch (`_steady_rows`, the per-vehicle code's floating-point operations, so
the same bits), and nothing of it is a Python loop over vehicles.

What such a step would have written into the vehicle's objects (its commander's `t`, `pos`, `vel`, `last_ref`,
`last_yaw`, the gimbal's time, the battery's charge, the tilt detector's state) is held here and written back
(`sync`) as soon as anything asks for it: a read of those attributes, a command of the commander, a failsafe's
or a mission's event, or the step that finds the vehicle no longer steady, which then steps it on the
per-vehicle path (`autopilot.flight.Autopilot`). A vehicle is admitted after a per-vehicle step that leaves it steady.
A vehicle that does not step in a period (its bundle lost or late on the link) stays: its last reference sample is
its own, a version of its group's samples (`_Group.history`, `FastPath.ver`), kept HISTORY_KEPT samples back.

A vehicle a ground station watches between its steps (the autopilot process's: the streams and the flight log read
its objects) takes the fast path `watched`: a read of what the fast path holds writes it back and the vehicle
stays (`write_back`); a write or a command still takes it off, and so does any message of a ground station but its
HEARTBEAT, before it is handled (`autopilot.gcs.server`). A change of configuration between steps takes a vehicle
off the fast path all the same (`Autopilot.set_params`, `Failsafes.cfg`, `Failsafes.battery`): its checks were
made with the configuration it was admitted with.
"""
from __future__ import annotations

import math
import struct

import numpy as np
from numba import njit

from l1quad.mavlink.mission import FENCE
from autopilot.groundphase import DESCENT_MPS, FLIGHT

# the vehicle's limits the kernel checks: state timeout s, tilt limit deg (inf: not watched), battery drain s,
# the charge's floor, the lowest charge without a warning, the tilt's trigger time s, the tilt limit deg below which a
# trip resets (watched or not, as `Failsafes._tilt` resets it)
L_STATE_TO, L_TILT, L_DRAIN, L_FLOOR, L_WARN, L_TILT_TRIGGER, L_TILT_RESET = range(7)
# what the fast path holds for the vehicle's objects: its commander's measurement (t s, position m, velocity m/s) and
# its tilt detector's state (`Failsafes.tilt_since` s, NaN for None; `tilt_tripped`, 0 or 1)
H_T, H_POS, H_VEL, H_TILT_SINCE, H_TILT_TRIPPED = 0, 1, 4, 7, 8
HISTORY_KEPT = 32  # a group's reference samples kept for its members that did not step (their bundles lost)
_ROW = struct.Struct("=10d")  # a reference row (p_d, v_d, a_d, psi_d) as float64, native order


@njit(cache=True)
def _steady_rows(rows, fast, scratch, valid, limits, held, charge, charge_t, keep):
    """keep[j]: vehicle rows[j] is on the fast path and stays steady in this step (scratch[j] = pos, vel, ODOMETRY
    age s, tilt deg, time us: `flight._gather`); for those its commander's measurement, its tilt detector and its
    battery's charge are stepped as `Commander.update` and `Failsafes.update` step them. A tilt that trips the
    detector in this step, an event to say, leaves the fast path instead. Returns how many were kept."""
    kept = 0
    for j in range(rows.shape[0]):
        i = rows[j]
        keep[j] = False
        if not fast[i]:
            continue
        t = scratch[j, 8] * 1e-6
        lim = limits[i]
        if scratch[j, 6] > lim[L_STATE_TO] or not valid[i]:  # the estimate lost: the failsafe acts
            continue
        tilt = scratch[j, 7]
        since, tripped = held[i, H_TILT_SINCE], held[i, H_TILT_TRIPPED] != 0.0
        if math.isfinite(tilt) and tilt > lim[L_TILT]:  # `Failsafes._tilt`: the detector counts (flying, watched)
            if math.isnan(since):
                since = t
            if not tripped and t - since >= lim[L_TILT_TRIGGER]:  # it trips now
                continue
        else:
            since = math.nan
            if tilt < lim[L_TILT_RESET]:
                tripped = False
        c = charge[i] - (t - charge_t[i]) / lim[L_DRAIN]
        c = max(c, lim[L_FLOOR])
        if c < lim[L_WARN]:  # a battery warning to say
            continue
        charge[i], charge_t[i] = c, t
        held[i, H_T] = t
        held[i, H_TILT_SINCE], held[i, H_TILT_TRIPPED] = since, 1.0 if tripped else 0.0
        for k in range(6):
            held[i, H_POS + k] = scratch[j, k]
        keep[j] = True
        kept += 1
    return kept


@njit(cache=True)
def _fly_reference(idx, js, row, R, armed, set_frac, ver, version):
    """Rows js of idx fly the group's reference `row` (p_d, v_d, a_d, psi_d), its sample `version`, with the law:
    R[idx[j]] = row, armed, no rotor speed set by the ground phase (what `Autopilot._vehicle_reference` gives a
    steady vehicle)."""
    for k in range(js.shape[0]):
        j = js[k]
        i = idx[j]
        for c in range(10):
            R[i, c] = row[c]
        armed[j] = True
        set_frac[j] = -1.0
        ver[i] = version


@njit(cache=True)
def _one_group(rows, fast, group_of, times):
    """The group of `rows` when every one is on the fast path, all in that group and at one time; else -1."""
    g = -1
    for j in range(rows.shape[0]):
        i = rows[j]
        if not fast[i] or times[j] != times[0]:
            return -1
        if j == 0:
            g = group_of[i]
        elif group_of[i] != g:
            return -1
    return g


def _groups(gid) -> list:
    """The distinct group numbers of gid (mostly one: every vehicle of a sweep's batch flies the same reference)."""
    if len(gid) == 0:
        return []
    first = int(gid[0])
    return [first] if (gid == first).all() else np.unique(gid).tolist()


class _Group:
    """Vehicles flying one shared reference in one mode with one configuration: what their steps share."""

    def __init__(self, c, fs_cfg, bat_cfg):
        self.ref, self.trajectory, self.mode = c.ref, c.trajectory, c.mode
        self.reached, self.actions = c._reached_seen, c._actions_seen
        self.dl_action, self.dl_timeout_s = fs_cfg.dl_action, fs_cfg.dl_timeout_s
        # the reference's last samples (p_d, psi_d) by version: each member's last is `FastPath.ver`'s (a member that
        # did not step, its bundle lost, keeps its own)
        self.version, self.history = 0, {}
        self.row = np.zeros(10)
        self._ahead = None  # `look_ahead`'s sample: (t_s, the sample, the trajectory's segment and its start then)
        self._ahead_row = np.zeros(10)  # and its row (`sample` swaps it with `row`)

    def remember(self, last_ref, last_yaw) -> int:
        """A version for a member's own last sample (a vehicle admitted)."""
        self.version += 1
        self.history[self.version] = (last_ref, last_yaw)
        return self.version

    def still(self, t_s: float, gcs_silence_s) -> bool:
        """The group's own checks before its step: no mission event to take, no data link lost."""
        tr = self.trajectory
        if tr is not None and (tr.reached_before(t_s) != self.reached or tr.actions_before(t_s) != self.actions
                               or (self.mode == "takeoff" and tr.finished)):
            return False
        return gcs_silence_s is None or not self.dl_action or gcs_silence_s <= self.dl_timeout_s

    def look_ahead(self, t_s: float) -> None:
        """The mission's sample at t_s (the next tick) taken now, while the simulator works (the autopilot process,
        after its answer): `sample(t_s)` uses it when the trajectory's segment is still the one it was taken in
        (`MissionTrajectory.peek`, `take`: the same sample, the trajectory left as `sample` leaves it)."""
        tr = self.trajectory
        out = tr.peek(t_s) if tr is not None and tr is self.ref else None
        self._ahead = None
        if out is not None and out[1][2] >= -DESCENT_MPS:  # (a descent's sample is left to `sample`)
            p, v, a, yaw = out
            _ROW.pack_into(self._ahead_row, 0, *p, *v, *a, yaw)
            self._ahead = (t_s, out, tr._seg, tr.t_seg)

    def ahead_row(self, t_s: float):
        """The row of the sample at t_s taken ahead (`look_ahead`, now when it was not), the trajectory's segment
        the same; None when there is none (a segment ends, a descent, a landing). `take_ahead` then takes it."""
        ahead = self._ahead_for(t_s)
        if ahead is None:
            self.look_ahead(t_s)
            ahead = self._ahead
        return None if ahead is None or self.trajectory.landed else self._ahead_row

    def _ahead_for(self, t_s: float):
        """`look_ahead`'s sample when it is of t_s and the trajectory's segment is still the one it was taken in."""
        tr, ahead = self.trajectory, self._ahead
        if ahead is not None and ahead[0] == t_s and tr._seg is ahead[2] and tr.t_seg == ahead[3]:
            return ahead
        return None

    def take_ahead(self, t_s: float) -> None:
        """`sample(t_s)` after `ahead_row(t_s)` gave the row, nothing sampled since: its row flown in version + 1."""
        if self.sample(t_s) is None:  # pragma: no cover - `ahead_row`'s checks are the ahead branch's of `sample`
            raise AssertionError("the sample taken ahead was not taken")

    def sample(self, t_s: float):
        """The reference at t_s as a row (p_d, v_d, a_d, psi_d; valid until the next sample), or None when the
        ground phase would not just fly it (a landing's end, a descent: the land detector watches)."""
        tr, ahead = self.trajectory, self._ahead_for(t_s)
        self._ahead = None
        if ahead is not None:
            p, _v, _a, yaw = tr.take(t_s, ahead[1])
            if tr.landed:  # (as below; a segment's end sets it, and the segment is the same)
                return None
            self.row, self._ahead_row = self._ahead_row, self.row
        else:
            out = self.ref.sample(t_s, None)
            if (tr is not None and tr.landed) or out[1][2] < -DESCENT_MPS:
                return None
            p, v, a, yaw = out
            _ROW.pack_into(self.row, 0, *p, *v, *a, yaw)  # (the row's ten float64, at half a slice assignment's cost)
        self.version += 1
        self.history[self.version] = (p, yaw)
        return self.row


def _commander_steady(c, shared) -> bool:
    tr = c.trajectory
    return (c.armed and not c.landed and shared.holds(c.ref) and c.armings == c.ground.armings
            and (tr is None or not tr.landed))


def _ground_steady(g) -> bool:
    d = g.detector
    return (g.state == FLIGHT and g.rotor_frac is None and g.push is None and not d.contact.state
            and not d.maybe.state and not d.landed.state and d.contact.since is None)


def _failsafes_steady(fs) -> bool:
    bat = fs._battery
    return (fs.estimate_lost_at is None and not fs.dl_lost and not fs.in_breach
            and fs._fence_items is fs.commander.plans.get(FENCE, ())
            and not (fs.cfg.gf_action and fs.fence.shapes) and bat._t is not None and bat.warning == 0)


def _payload_steady(p) -> bool:
    g, cam = p.gimbal, p.camera
    return (g.mode not in ("roi", "home") and not g.yaw_lock and g.pitch == g.target[0] and g.yaw == g.target[1]
            and cam.distance_m <= 0 and not cam.interval_running)


class FastPath:
    """The fast path's state over a batch of n vehicles (module docstring)."""

    def __init__(self, vehicles, shared, on: bool, watched: bool = False):
        """`on`: whether the vehicles may take the fast path; `watched`: a ground station reads their objects
        between steps (module docstring)."""
        n = len(vehicles)
        self.vehicles = vehicles
        self.shared = shared
        self.on = on
        self.watched = watched
        self.fast = np.zeros(n, dtype=np.bool_)
        self.group_of = np.full(n, -1, dtype=np.int64)
        self.ver = np.zeros(n, dtype=np.int64)  # the version of each vehicle's last reference sample in its group
        self.groups: list[_Group] = []
        self._keys: dict = {}
        self.limits = np.zeros((n, 7))
        self.held = np.zeros((n, 9))
        self.charge = np.zeros(n)
        self.charge_t = np.zeros(n)
        self.keep = np.zeros(n, dtype=np.bool_)
        self._every = np.arange(n, dtype=np.int64)  # row positions 0..m-1 (read only)
        self._none = self._every[:0]
        # the arrays of a steady step, in the order of `ground.campaign.kernels._period` (all kept in place)
        self.arrays_of_step = (self._every, self.fast, self.limits, self.held, self.charge, self.charge_t, self.keep,
                               self.ver)
        self._syncs = [self._syncer(i) for i in range(n)]
        self._backs = [self._writer(i) for i in range(n)]

    def _syncer(self, i: int):
        return lambda: self.sync(i)

    def _writer(self, i: int):
        return lambda: self.write_back(i)

    def admit(self, i: int) -> None:
        """After vehicle i's per-vehicle step: on the fast path from the next step when it is steady."""
        v = self.vehicles[i]
        c, fs = v.commander, v.failsafes
        if not (self.on and _commander_steady(c, self.shared) and _ground_steady(c.ground)
                and _failsafes_steady(fs) and _payload_steady(c.payload)):
            return
        bat = fs._battery
        key = (id(c.ref), c.mode, c._reached_seen, c._actions_seen, fs.cfg, bat.cfg)
        g = self._keys.get(key)
        if g is None:
            g = self._keys[key] = len(self.groups)
            self.groups.append(_Group(c, fs.cfg, bat.cfg))
        self.ver[i] = self.groups[g].remember(c._v_last_ref, c._v_last_yaw)
        cfg, bc = fs.cfg, bat.cfg
        self.limits[i] = (cfg.state_timeout_s, cfg.tilt_max_deg if cfg.tilt_action else math.inf, bc.drain_s,
                          bc.min_pct / 100.0, max(bc.low_thr, bc.crit_thr, bc.emergen_thr), cfg.tilt_trigger_s,
                          cfg.tilt_max_deg)
        self.held[i] = (c._v_t, *c._v_pos, *c._v_vel, math.nan if fs.tilt_since is None else fs.tilt_since,
                        1.0 if fs.tilt_tripped else 0.0)
        self.charge[i], self.charge_t[i] = bat.charge, bat._t
        self.group_of[i] = g
        self.fast[i] = True
        c._lazy = self._syncs[i]
        c._lazy_read = self._backs[i] if self.watched else c._lazy

    def sync(self, i: int) -> None:
        """Vehicle i off the fast path: what its steps there wrote, written into its objects."""
        c = self.vehicles[i].commander
        c._lazy = c._lazy_read = None
        self.fast[i] = False
        self.write_back(i)

    def write_back(self, i: int) -> None:
        """What vehicle i's steps on the fast path wrote, written into its objects (it stays on the fast path)."""
        v = self.vehicles[i]
        c = v.commander
        h = self.held[i].tolist()
        c._v_t, c._v_pos, c._v_vel = h[H_T], tuple(h[H_POS:H_POS + 3]), tuple(h[H_VEL:H_VEL + 3])
        c._v_last_ref, c._v_last_yaw = self.groups[int(self.group_of[i])].history[int(self.ver[i])]
        c.payload.gimbal.t = h[H_T]
        fs = v.failsafes
        fs.tilt_since = None if math.isnan(h[H_TILT_SINCE]) else h[H_TILT_SINCE]
        fs.tilt_tripped = h[H_TILT_TRIPPED] != 0.0
        bat = fs._battery
        bat.charge, bat._t = float(self.charge[i]), float(self.charge_t[i])

    def warm_up(self, scratch, valid, R, armed, set_frac) -> None:
        """Load the kernels from numba's cache (when on): calls over no rows with `Autopilot.step`'s arrays."""
        if self.on:
            none = self._none
            _one_group(none, self.fast, self.group_of, none)
            _steady_rows(none, self.fast, scratch[:0], valid, self.limits, self.held, self.charge, self.charge_t,
                         self.keep[:0])
            _fly_reference(none, none, R[0], R, armed[:0], set_frac[:0], self.ver, 0)

    def leave_all(self) -> None:
        """Every vehicle off the fast path (their configuration changed); each rejoins after a per-vehicle step."""
        if self.fast.any():
            self._sync_rows(np.flatnonzero(self.fast))

    def step(self, idx, times, scratch, valid, gcs_silence_s, R, armed, set_frac):
        """The fast path of one step over the rows idx (`Autopilot.step`): returns (rows stepped here, rows to step
        on the per-vehicle path from the reference on (their update done here)); the others' of idx left, their
        vehicles off the fast path. The rows stepped here have their reference in R, armed[j] and set_frac[j] (-1:
        the law's rotor speeds) as the per-vehicle path would give them."""
        g = _one_group(idx, self.fast, self.group_of, times)  # (the fast vehicles not stepping now stay)
        if g >= 0:  # the common case: every row fast, in one group, at one time
            return self._step_group(g, idx, times, scratch, valid, gcs_silence_s, R, armed, set_frac)
        fast_rows = np.flatnonzero(self.fast[idx])
        if len(fast_rows) == 0:
            return fast_rows, fast_rows
        if times.min() != times.max():  # one reference sample per group needs one time
            self._sync_rows(idx[fast_rows])
            return fast_rows[:0], fast_rows[:0]
        t_s = float(times[0]) * 1e-6
        gid = self.group_of[idx[fast_rows]]
        for g in _groups(gid):
            if not self.groups[g].still(t_s, gcs_silence_s):
                self._sync_rows(idx[fast_rows[gid == g]])
        keep = self.keep[:len(idx)]
        _steady_rows(idx, self.fast, scratch, valid, self.limits, self.held, self.charge, self.charge_t, keep)
        return self._sample(idx, fast_rows, keep, t_s, R, armed, set_frac)

    def _step_group(self, g, idx, times, scratch, valid, gcs_silence_s, R, armed, set_frac):
        """`step` when every row of idx is fast in group g at one time: the same checks, without the gathers."""
        m = len(idx)
        every, keep = (self._every, self.keep) if m == len(self.keep) else (self._every[:m], self.keep[:m])
        t_s = float(times[0]) * 1e-6
        group = self.groups[g]
        if not group.still(t_s, gcs_silence_s):
            self._sync_rows(idx)
            return every[:0], every[:0]
        kept = _steady_rows(idx, self.fast, scratch, valid, self.limits, self.held, self.charge, self.charge_t, keep)
        if kept < m:
            return self._sample(idx, every, keep, t_s, R, armed, set_frac)
        row = group.sample(t_s)
        if row is None:  # the ground phase has work: the rest of the step per vehicle
            self._sync_rows(idx)
            return every[:0], every
        self._flown(g, idx, every, row, R, armed, set_frac)
        return every, self._none

    def _sample(self, idx, fast_rows, keep, t_s, R, armed, set_frac):
        """After the kernel: the fast rows it did not keep leave; each group of the kept samples its reference."""
        self._sync_rows(idx[fast_rows[~keep[fast_rows]]])
        kept = np.flatnonzero(keep)
        gid = self.group_of[idx[kept]]
        stepped, reference = [], []
        for g in _groups(gid):
            js = kept[gid == g]
            row = self.groups[g].sample(t_s)
            if row is None:  # the ground phase has work: the rest of the step per vehicle
                self._sync_rows(idx[js])
                reference.append(js)
            else:
                self._flown(g, idx, js, row, R, armed, set_frac)
                stepped.append(js)
        return (np.concatenate(stepped) if stepped else kept[:0]), (np.concatenate(reference) if reference
                                                                   else kept[:0])

    def _flown(self, g, idx, js, row, R, armed, set_frac) -> None:
        """Rows js of idx fly group g's sample `row` (`_fly_reference`), and the group's history is cut back."""
        _fly_reference(idx, js, row, R, armed, set_frac, self.ver, self.groups[g].version)
        self.cut_history(g)

    def cut_history(self, g: int) -> None:
        """After a step of group g's: its history of samples cut back to the members' last HISTORY_KEPT (a member
        whose bundles were lost for longer leaves the fast path)."""
        group = self.groups[g]
        if len(group.history) > 2 * HISTORY_KEPT:
            floor = group.version - HISTORY_KEPT
            members = np.flatnonzero(self.fast & (self.group_of == g))
            self._sync_rows(members[self.ver[members] <= floor])
            group.history = {v: h for v, h in group.history.items() if v > floor}

    def _sync_rows(self, rows) -> None:
        for i in rows.tolist():
            self.sync(i)
