"""Scenario files: shipped ones load, bad keys and values are clear errors naming the key and the file."""
import pytest

from ground import scenario as scen
from l1quad.config import ConfigError


@pytest.mark.parametrize("name", ["circle", "wind", "damage"])
def test_shipped_scenarios_load(name):
    sc = scen.load(name)
    assert sc.name == name
    assert sc.sim.steps == round(sc.duration_s / sc.sim.ts_s)


def test_set_overrides_nested_values():
    sc = scen.load("wind", ["wind.w20_mps=12.5", "autopilot.translation.k1=2.0", "model=\"rigid-body\""])
    assert sc.sim.wind.w20_mps == 12.5
    assert sc.autopilot.translation.k1 == 2.0
    assert sc.sim.model == "rigid-body"


@pytest.mark.parametrize("item, words", [
    ("wind.w20_mps=-3", ["sim.wind.w20_mps", "range"]),
    ("wind.speed=3", ["unknown key sim.wind.speed"]),
    ("autopilot.translation.mu=3", ["autopilot.translation.mu"]),
    ("bogus=1", ["unknown key bogus"]),
    ("damage.factor=\"x\"", ["sim.damage.factor", "number"]),
    ("model=\"warp\"", ["sim.model"]),
    ("faults.sim_link.los=0.1", ["unknown key faults.sim_link.los"]),
    ("faults.sim_link.loss=1.5", ["faults.sim_link.loss", "range"]),
    ("faults.gcs_link.latency_ms=-1", ["faults.gcs_link.latency_ms", "range"]),
    ("faults.noise.gyro_radps=[-0.1,0,0]", ["faults.noise.gyro_radps", "standard deviation"]),
    ("faults.noise.odometry_pos_m=[0.1,0.1]", ["faults.noise.odometry_pos_m", "3 elements"]),
    ("faults.gps_loss_s=[5,2]", ["faults.gps_loss_s", "t0 < t1"]),
    ("faults.sim_link.outage_s=[1,2]", ["faults.sim_link.outage_s", "windows"]),
    ("faults.bogus=1", ["unknown key faults.bogus"]),
    ("faults=3", ["faults must be a table"]),
])
def test_bad_values_name_the_key_and_the_set_they_were_typed_in(item, words):
    """A mistake typed on the command line is the command line's: the message names that --set, not the file."""
    with pytest.raises(ConfigError) as exc:
        scen.load("wind", ["wind.w20_mps=12.5", item])  # a good --set before it is not blamed
    msg = str(exc.value)
    assert msg.startswith(f"--set {item} (on the command line): ") and "wind.toml" not in msg, msg
    assert "w20_mps=12.5" not in msg
    for w in words:
        assert w in msg


def test_a_mistake_in_the_file_names_the_file_also_beside_sets(tmp_path):
    f = tmp_path / "typo.toml"
    f.write_text("[sim.wind]\nw20_mp = 15\n")
    with pytest.raises(ConfigError) as exc:
        scen.load(str(f), ["wind.w20_mps=12.5"])
    msg = str(exc.value)
    assert msg.startswith(f"{f}: unknown key sim.wind.w20_mp") and "--set" not in msg, msg


def test_unknown_scenario_lists_known_ones():
    with pytest.raises(ConfigError, match="known scenarios: .*circle"):
        scen.find("nope")


def test_malformed_set_and_toml(tmp_path):
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        scen.parse_set("wind.w20_mps")
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = [\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        scen.load(str(bad))


def test_missing_obstacle_key_is_named(tmp_path):
    f = tmp_path / "o.toml"
    f.write_text("[[obstacles]]\ncentre_m = [0, 0, 0]\n")
    with pytest.raises(ConfigError, match=r"obstacles\[0\].centre_m"):
        scen.load(str(f))
