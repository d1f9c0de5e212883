"""The law's array layouts (`autopilot.laws.layout`, `l1quad.config.Layout`): the telemetry sample carries the
diagnostics in their order, the gain layout names the parameters with their units, gain_vector puts each where the
kernels read it, and docs/law-arrays.md is the layouts' own table."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from autopilot.laws import layout as lay
from autopilot.laws.catalog import LAWS
from autopilot.laws.params import ControllerParams, LoopGains, NominalVehicle, RobustParams, gain_vector
from l1quad import telemetry
from l1quad.config import Field, Layout

ROOT = Path(__file__).resolve().parents[1]


def _spec(fields):
    return [(f.name, f.size, f.unit) for f in fields]


def test_the_control_sample_carries_the_law_diagnostics_in_their_order():
    s = telemetry.CONTROL_SAMPLE
    first = [f.name for f in s.fields].index(lay.DIAGNOSTICS.fields[0].name)
    middle = s.fields[first:first + len(lay.DIAGNOSTICS.fields)]
    assert _spec(middle) == _spec(lay.DIAGNOSTICS.fields)
    at = s.offset(lay.DIAGNOSTICS.fields[0].name)
    assert telemetry.CONTROL_FIELDS[at:at + lay.ND] == lay.DIAGNOSTICS.names()
    assert telemetry.CONTROL_FIELDS[at + lay.D_SAT] == "saturated_rotors"


@pytest.mark.parametrize("block, cls, skip", [(lay.LOOP_GAINS, LoopGains, ()),
                                              (lay.VEHICLE_GAINS, NominalVehicle, ()),
                                              (lay.ROBUST_GAINS, RobustParams, ("translation_omega_c",))])
def test_a_gain_block_is_its_parameters_class_with_the_same_units(block, cls, skip):
    params = [(f.name, f.metadata["unit"]) for f in dataclasses.fields(cls) if f.name not in skip]
    assert [(f.name, f.unit) for f in block.fields] == params


def _distinct_params() -> ControllerParams:
    """Parameters whose packed values differ from each other and from the defaults, the robust profile on."""
    vals = iter(np.linspace(0.011, 0.9, 64).tolist())
    loop = lambda: LoopGains(**{f.name: next(vals) + (1.1 if f.name in ("lam", "mu") else 0.0)  # noqa: E731
                                for f in dataclasses.fields(LoopGains)})
    return ControllerParams(controller="l1-stc", profile="robust", translation=loop(), rotation=loop(),
                            vehicle=NominalVehicle(**{f.name: next(vals) for f in dataclasses.fields(NominalVehicle)}),
                            ts_s=0.05, ff_mode=2, uz_min_frac=0.3,
                            robust=RobustParams(rate_tau_s=0.2, l1_input_translation=1, l1_input_rotation=2,
                                                l1_blend_radps=4.0, l1_filter_order=2, delay_compensation=1,
                                                delay_periods=7.0, translation_omega_c=37.0, l1_lead_s=0.5,
                                                lead_noise_mps=0.25))


def test_gain_vector_puts_every_parameter_where_its_offset_says():
    p = _distinct_params()
    G = gain_vector(p)
    for name, obj in (("translation", p.translation), ("rotation", p.rotation), ("vehicle", p.vehicle),
                      ("robust", p.robust)):
        block = lay.GAINS.field(name).block
        for f in block.fields:
            robust_wc = (name, f.name) == ("translation", "omega_c")  # the robust profile's own bandwidth
            want = p.robust.translation_omega_c if robust_wc else getattr(obj, f.name)
            assert G[lay.GAINS.offset(f"{name}.{f.name}")] == want, (name, f.name)
    assert (G[lay.G_TS], G[lay.G_FF], G[lay.G_UZMIN]) == (0.05, 2.0, 0.3)
    assert (G[lay.G_SURFACE], G[lay.G_L1]) == (lay.SURFACE_LINEAR, 1.0) and not LAWS["l1-stc"].terminal_surface
    paper = gain_vector(dataclasses.replace(p, profile="paper"))
    assert paper[lay.G_WC] == p.translation.omega_c and paper[lay.G_SMITH] == lay.SMITH_OFF


def test_a_layout_counts_its_offsets_and_names_what_is_wrong():
    inner = Layout("inner", (Field("a", 3), Field("b")))
    outer = Layout("outer", (Field("t"), Field("inner", inner.size, block=inner), Field("w", 4)))
    assert (outer.size, outer.offset("inner.b"), outer.offset("w")) == (9, 4, 5)
    assert outer.names() == ("t", "inner.a_x", "inner.a_y", "inner.a_z", "inner.b", "w_1", "w_2", "w_3", "w_4")
    out = np.zeros(outer.size)
    outer.pack(out, {"t": 1.0, "inner": {"a": (2.0, 3.0, 4.0), "b": 5.0}, "w": (6.0, 7.0, 8.0, 9.0)})
    assert out.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    with pytest.raises(KeyError, match="has no field 'c'; it has a, b"):
        outer.offset("inner.c")
    with pytest.raises(KeyError):
        outer.pack(out, {"t": 1.0})
    with pytest.raises(ValueError, match="'t' is repeated"):
        Layout("bad", (Field("t"), Field("t")))


def test_docs_law_arrays_is_the_layouts_table():
    assert (ROOT / "docs" / "law-arrays.md").read_text() == lay.tables(), \
        "regenerate: python -m autopilot.laws.layout > docs/law-arrays.md"
