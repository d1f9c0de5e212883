"""The MAVLink parameter protocol over `ControllerParams`, plus parameters registered by other modules.

Parameter table (derived from the dataclass fields of `autopilot.laws.params`, so ranges, units and docs live in one
place): the Table 2 gains of both loops, `TR_SL TR_ALPHA TR_BETA TR_LAMBDA TR_MU TR_K1 TR_K2 TR_L1_AS TR_L1_WC`
and the same with `RT_`; the nominal vehicle `VEH_MASS VEH_ARM VEH_IXX VEH_IYY VEH_IZZ VEH_JR VEH_LIFT_B
VEH_DRAG_D VEH_GRAVITY VEH_OMEGA_MAX VEH_ROTOR_TC`; the options `CTRL_TS` (read-only: the loop period is fixed at
start-up) `CTRL_FF_MODE CTRL_UZ_MIN`; the control law `CTRL_LAW` (INT32 enum: 0 stc, 1 nftstc, 2 l1-stc,
3 l1-nftstc), the profile `CTRL_PROFILE` (0 paper, 1 robust) and the robust profile's elements `RB_*`
(docs/robustness.md).
Other modules add theirs with `register(...)` before the first GCS connects (the protocol needs a fixed table).

Encoding. Floats are MAV_PARAM_TYPE_REAL32. Integers are MAV_PARAM_TYPE_INT32, **bytewise**: the int32's four
bytes are sent as the bytes of `param_value` (what PX4 does; QGroundControl and MAVSDK decode it so for a PX4
autopilot, MAVProxy's `mavset` encodes it so; the vehicle should advertise
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, `ENCODING_CAPABILITY`). A PARAM_SET must carry the parameter's own
type; an INT32 param sent as REAL32 (C-cast style) is refused with a STATUSTEXT that says so. Python floats quiet
signalling NaNs, so the int32 bit patterns 0x7F800001..0x7FBFFFFF and 0xFF800001..0xFFBFFFFF cannot travel
through pymavlink; `register` refuses INT32 ranges that reach them.

Behaviour. PARAM_REQUEST_LIST is answered with every PARAM_VALUE (consistent `param_count`, `param_index` 0..n-1)
in one list: the caller must pace them (e.g. 20 per 10 ms tick) so a UDP receive buffer is not overrun;
`iter_values()` is the same as a generator. PARAM_REQUEST_READ works by name (`param_index` -1) or by index.
PARAM_SET in range stores the value and answers PARAM_VALUE with it; out of range, NaN/inf, wrong type, read-only,
or a value the controller rejects (e.g. TR_MU >= TR_LAMBDA) answers a STATUSTEXT (WARNING) with the reason and then
PARAM_VALUE with the unchanged old value; an unknown name gets the STATUSTEXT only. Each accepted change bumps
`version`, so the control loop can pick up `params` / `gain_vector(params)` at its next step, and calls
`on_change(name, value)`.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Callable, Hashable, Iterator

from l1quad.config import ConfigError, check_ranges
from l1quad.mavlink.mav import AUTOPILOT_COMPONENT, MAV, SYSTEM_ID, decode_int32, encode_int32, to_float32
from l1quad.mavlink.mission import status_text

from autopilot.laws.params import ControllerParams

REAL32, INT32 = MAV.MAV_PARAM_TYPE_REAL32, MAV.MAV_PARAM_TYPE_INT32
ENCODING_CAPABILITY = MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
_NAME_RE = re.compile(r"^[A-Z0-9_]{1,16}$")
_UNSENDABLE_INT32 = ((0x7F800001, 0x7FBFFFFF), (0xFF800001 - 2**32, 0xFFBFFFFF - 2**32))

_LOOP = {"s_l": "SL", "alpha": "ALPHA", "beta": "BETA", "lam": "LAMBDA", "mu": "MU", "k1": "K1", "k2": "K2",
         "a_s": "L1_AS", "omega_c": "L1_WC"}
_VEHICLE = {"mass_kg": "MASS", "arm_m": "ARM", "ixx_kgm2": "IXX", "iyy_kgm2": "IYY", "izz_kgm2": "IZZ",
            "jr_kgm2": "JR", "lift_coeff": "LIFT_B", "drag_coeff": "DRAG_D", "gravity_mps2": "GRAVITY",
            "omega_max_radps": "OMEGA_MAX", "rotor_tc_s": "ROTOR_TC"}
_TOP = {"controller": "LAW", "ts_s": "TS", "ff_mode": "FF_MODE", "uz_min_frac": "UZ_MIN"}
_ROBUST = {"rate_tau_s": "RATE_TAU", "l1_input_translation": "L1IN_TR", "l1_input_rotation": "L1IN_RT",
           "l1_blend_radps": "BLEND_WB", "l1_filter_order": "L1_ORDER", "delay_compensation": "DELAY_CMP",
           "delay_periods": "DELAY", "translation_omega_c": "TR_WC", "l1_lead_s": "L1_LEAD",
           "lead_noise_mps": "LEAD_NOISE"}
_PREFIX = {"translation": ("TR_", _LOOP, "translation "), "rotation": ("RT_", _LOOP, "rotation "),
           "vehicle": ("VEH_", _VEHICLE, "nominal "), "robust": ("RB_", _ROBUST, "robust profile: ")}
READONLY_FIELDS = {("ts_s",)}
_DOC = {"mass_kg": "mass", "arm_m": "arm length, centre to rotor", "ixx_kgm2": "inertia about body x",
        "iyy_kgm2": "inertia about body y", "izz_kgm2": "inertia about body z", "jr_kgm2": "rotor inertia",
        "lift_coeff": "lift coefficient b, f = b Omega^2", "drag_coeff": "drag coefficient d, tau = d Omega^2",
        "gravity_mps2": "gravity"}


_f32 = to_float32


def _name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


@dataclass(frozen=True)
class ParamMeta:
    """One parameter: wire name and type, default, inclusive range, unit, description."""
    name: str
    index: int
    type: int
    default: float
    lo: float
    hi: float
    unit: str = ""
    doc: str = ""
    readonly: bool = False
    path: tuple = ()          # field path in ControllerParams, () for registered params
    choices: tuple = ()       # enum labels for INT32 enum params (value = index)


class ParamServer:
    """Parameters of this vehicle behind PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET."""

    def __init__(self, params: ControllerParams | None = None, system_id: int = SYSTEM_ID,
                 component_id: int = AUTOPILOT_COMPONENT, on_change: Callable[[str, float], None] | None = None):
        self.system_id, self.component_id = system_id, component_id
        self.on_change = on_change
        self._params = params if params is not None else ControllerParams()
        self._meta: list[ParamMeta] = []
        self._by_name: dict[str, ParamMeta] = {}
        self._extra: dict[str, float] = {}
        self.version = 0
        self.errors, self.last_error = 0, ""  # messages whose handling raised (a bug or a malformed message)
        self._build_controller_table()

    # -- table ------------------------------------------------------------------------------------------------
    def _add(self, meta: ParamMeta) -> ParamMeta:
        if not _NAME_RE.match(meta.name):
            raise ValueError(f"parameter name {meta.name!r} must be 1-16 characters of A-Z, 0-9, _")
        if meta.name in self._by_name:
            raise ValueError(f"parameter {meta.name} is already defined")
        if not meta.lo <= meta.default <= meta.hi:
            raise ValueError(f"{meta.name}: default {meta.default} is outside [{meta.lo}, {meta.hi}]")
        if meta.type == INT32:
            for a, b in _UNSENDABLE_INT32:
                if meta.lo <= b and meta.hi >= a:
                    raise ValueError(f"{meta.name}: INT32 range [{meta.lo}, {meta.hi}] reaches values that cannot "
                                     f"be sent bytewise through pymavlink ({a}..{b})")
        elif meta.type != REAL32:
            raise ValueError(f"{meta.name}: only MAV_PARAM_TYPE_REAL32 and MAV_PARAM_TYPE_INT32 are supported")
        meta = dataclasses.replace(meta, index=len(self._meta))
        self._meta.append(meta)
        self._by_name[meta.name] = meta
        return meta

    def _build_controller_table(self) -> None:
        defaults = ControllerParams()

        def walk(obj, dflt, path, prefix, names, docpre):
            for f in dataclasses.fields(obj):
                value, dval = getattr(obj, f.name), getattr(dflt, f.name)
                if dataclasses.is_dataclass(value):
                    pre, sub, dp = _PREFIX.get(f.name, (f.name.upper()[:6] + "_", {}, f.name + " "))
                    walk(value, dval, path + (f.name,), pre, sub, dp)
                    continue
                name = prefix + names.get(f.name, f.name.upper())
                md = f.metadata
                doc = _DOC.get(f.name) or md.get("doc") or f.name.replace("_", " ")
                if md.get("choices"):
                    choices = tuple(md["choices"])
                    doc = f"{doc}: " + ", ".join(f"{i} {c}" for i, c in enumerate(choices))
                    self._add(ParamMeta(name, 0, INT32, choices.index(dval), 0, len(choices) - 1, "",
                                        docpre + doc if docpre else doc, False, path + (f.name,), choices))
                elif isinstance(value, bool):
                    self._add(ParamMeta(name, 0, INT32, int(dval), 0, 1, "", doc, False, path + (f.name,)))
                elif isinstance(value, (int, float)):
                    lo = md.get("lo") if md.get("lo") is not None else -math.inf
                    hi = md.get("hi") if md.get("hi") is not None else math.inf
                    typ = INT32 if isinstance(value, int) else REAL32
                    self._add(ParamMeta(name, 0, typ, dval, lo, hi, md.get("unit", ""), docpre + doc,
                                        (path + (f.name,)) in READONLY_FIELDS, path + (f.name,)))
                # tuples and other field kinds are not parameters

        walk(self._params, defaults, (), "CTRL_", _TOP, "")

    def register(self, name: str, default: float, lo: float, hi: float, unit: str = "", doc: str = "",
                 type: int = REAL32, readonly: bool = False) -> ParamMeta:
        """Add a parameter owned by another module (limits, failsafes...); read it back with `get(name)`."""
        if type == INT32:
            for v in (default, lo, hi):
                if float(v) != int(v):
                    raise ValueError(f"{name}: INT32 default and range must be integers")
            default, lo, hi = int(default), int(lo), int(hi)
        else:
            default, lo, hi = float(default), float(lo), float(hi)
        meta = self._add(ParamMeta(name, 0, type, default, lo, hi, unit, doc, readonly))
        self._extra[name] = default
        return meta

    # -- values -----------------------------------------------------------------------------------------------
    @property
    def params(self) -> ControllerParams:
        """The current controller parameters (a new frozen object after each accepted change)."""
        return self._params

    @property
    def count(self) -> int:
        """Number of parameters (PARAM_VALUE.param_count)."""
        return len(self._meta)

    def names(self) -> list[str]:
        """All parameter names in index order."""
        return [m.name for m in self._meta]

    def meta(self, name: str) -> ParamMeta:
        """Metadata of `name` (KeyError if unknown)."""
        return self._by_name[name]

    def get(self, name: str):
        """Current value of `name`: int for INT32 params, float for REAL32."""
        m = self._by_name[name]
        if not m.path:
            return self._extra[name]
        v = self._params
        for p in m.path:
            v = getattr(v, p)
        if m.choices:
            return m.choices.index(v)
        return int(v) if m.type == INT32 else float(v)

    def values(self) -> dict:
        """{name: value} of every parameter."""
        return {m.name: self.get(m.name) for m in self._meta}

    def set(self, name: str, value) -> tuple[bool, str]:
        """Set locally with the same checks as PARAM_SET: (True, "") or (False, reason)."""
        m = self._by_name.get(name)
        if m is None:
            return False, f"unknown parameter {name}"
        return self._apply(m, value)

    def _apply(self, m: ParamMeta, value) -> tuple[bool, str]:
        if m.readonly:
            return False, f"{m.name} is read-only at run time"
        if m.type == INT32:
            if isinstance(value, float) and not value.is_integer():
                return False, f"{m.name}={value} refused: not an integer"
            value = int(value)
            if not m.lo <= value <= m.hi:
                return False, f"{m.name}={value} refused: outside [{m.lo}, {m.hi}]"
        else:
            value = float(value)
            if not math.isfinite(value):
                return False, f"{m.name}={value} refused: not a finite number"
            if not _f32(m.lo) <= value <= _f32(m.hi):  # bounds as float32, like the value on the wire
                return False, f"{m.name}={value:.6g} refused: outside [{m.lo:g}, {m.hi:g}] {m.unit}".rstrip()
            value = min(max(value, m.lo), m.hi)
        old = self.get(m.name)
        if m.path:
            try:
                new_params = self._replaced(m, value)
            except ConfigError as exc:
                return False, f"{m.name}={value:g} refused: {exc}"
            self._params = new_params
        else:
            self._extra[m.name] = value
        if value != old:
            self.version += 1
            if self.on_change is not None:
                try:
                    self.on_change(m.name, value)
                except Exception as exc:  # noqa: BLE001 - the value is set and announced; the callback's bug is recorded
                    self.errors += 1
                    self.last_error = f"on_change: {type(exc).__name__}: {exc}"
        return True, ""

    def _replaced(self, m: ParamMeta, value) -> ControllerParams:
        """A copy of the controller params with `m` set, checked by the dataclasses' own validation."""
        cur = self._params
        for p in m.path:
            cur = getattr(cur, p)
        stored = m.choices[value] if m.choices else bool(value) if isinstance(cur, bool) else value

        def rebuild(obj, path):
            if len(path) == 1:
                new = dataclasses.replace(obj, **{path[0]: stored})
            else:
                new = dataclasses.replace(obj, **{path[0]: rebuild(getattr(obj, path[0]), path[1:])})
            check_ranges(new)
            post = getattr(new, "validate", None)
            if post is not None:
                post()
            return new

        return rebuild(self._params, m.path)

    # -- protocol ---------------------------------------------------------------------------------------------
    def value_msg(self, name: str):
        """The PARAM_VALUE announcing the current value of `name`."""
        m = self._by_name[name]
        v = self.get(name)
        wire = encode_int32(v) if m.type == INT32 else float(v)
        return MAV.MAVLink_param_value_message(m.name.encode("ascii"), wire, m.type, len(self._meta), m.index)

    def iter_values(self) -> Iterator:
        """Every PARAM_VALUE, index order (the answer to PARAM_REQUEST_LIST, as a generator)."""
        for m in list(self._meta):
            yield self.value_msg(m.name)

    def handle(self, msg, sender: Hashable = None) -> list:
        """Replies to one received message ([] if it is not a parameter message for us)."""
        t = msg.get_type()
        if t not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return []
        try:
            if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
                return []
            if t == "PARAM_REQUEST_LIST":
                return list(self.iter_values())
            if t == "PARAM_REQUEST_READ":
                return self._on_read(msg)
            return self._on_set(msg)
        except Exception as exc:  # noqa: BLE001 - a malformed message must never take the vehicle's link loop down
            self.errors += 1
            self.last_error = f"{t}: {type(exc).__name__}: {exc}"
            return []

    def _lookup(self, name: str) -> ParamMeta | None:
        m = self._by_name.get(name)
        if m is None:
            m = self._by_name.get(name.upper())
        return m

    def _warn(self, text: str) -> list:
        return status_text(MAV.MAV_SEVERITY_WARNING, text)

    def _on_read(self, msg) -> list:
        idx = msg.param_index
        if idx == -1:
            name = _name(msg.param_id)
            m = self._lookup(name)
            if m is None:
                return self._warn(f"unknown parameter {name}")
        elif 0 <= idx < len(self._meta):
            m = self._meta[idx]
        else:
            return self._warn(f"no parameter with index {idx} (0..{len(self._meta) - 1})")
        return [self.value_msg(m.name)]

    def _on_set(self, msg) -> list:
        name = _name(msg.param_id)
        m = self._lookup(name)
        if m is None:
            return self._warn(f"unknown parameter {name}")
        if msg.param_type != m.type:
            want = "INT32" if m.type == INT32 else "REAL32"
            got = {REAL32: "REAL32", INT32: "INT32"}.get(msg.param_type, f"type {msg.param_type}")
            hint = " (bytewise)" if m.type == INT32 else ""
            ok, reason = False, f"{m.name} is {want}{hint}, PARAM_SET sent {got}"
        else:
            value = decode_int32(msg.param_value) if m.type == INT32 else float(msg.param_value)
            ok, reason = self._apply(m, value)
            if not ok and m.type == INT32:
                f = float(msg.param_value)
                if math.isfinite(f) and f.is_integer() and f != 0 and m.lo <= f <= m.hi:
                    reason += f" (got float {f:g}: INT32 values are bytewise encoded)"
        out = [] if ok else self._warn(reason)
        out.append(self.value_msg(m.name))
        return out


def startup_params(items, environ) -> dict:
    """{NAME: value} from `--param NAME=VALUE` items and PX4 SITL's PX4_PARAM_NAME=VALUE environment variables (the
    command line wins); ConfigError naming the item that is not NAME=number."""
    env = [(k[len("PX4_PARAM_"):], v, f"{k}={v}") for k, v in sorted(environ.items()) if k.startswith("PX4_PARAM_")]
    cli = [(*item.split("=", 1), f"--param {item}") if "=" in item else (item, None, f"--param {item}")
           for item in items]
    out = {}
    for name, value, where in env + cli:
        try:
            out[name.strip().upper()] = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected NAME=VALUE with a number, e.g. COM_DISARM_PRFLT=-1") from None
    return out


def apply_startup_params(params: ParamServer, values: dict) -> None:
    """Set `values` on the table with PARAM_SET's checks; ConfigError naming the first one refused."""
    for name, value in values.items():
        ok, reason = params.set(name, value)
        if not ok:
            raise ConfigError(f"--param {name}={value:g}: {reason}")
