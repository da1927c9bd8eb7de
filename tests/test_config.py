import pytest

from autonomy.config import Config, profile, with_overrides


def test_profiles_differ_in_speed_only_where_documented():
    paper, fast = profile("paper"), profile("fast")
    assert paper.sim.servo.tip_speed_mps == 0.01
    assert fast.sim.servo.tip_speed_mps == 0.05
    assert paper.execution.max_step_m == 0.025 and paper.planning.safety_margin_m == 0.001
    with pytest.raises(ValueError, match="unknown profile"):
        profile("turbo")


def test_overrides_set_nested_fields_with_types_checked():
    c = with_overrides(Config(), ["execution.max_step_m=0.05", "sim.scene.fragments=3", "sim.scene.layout=packed"])
    assert c.execution.max_step_m == 0.05 and c.sim.scene.fragments == 3 and c.sim.scene.layout == "packed"
    c = with_overrides(Config(), ["sim.cables.hysteresis_rad=[0,0,0,0,0,0]"])
    assert c.sim.cables.hysteresis_rad == (0.0,) * 6


@pytest.mark.parametrize(
    "item, message",
    [
        ("execution.max_stp_m=1", "unknown setting"),
        ("execution=1", "is a section"),
        ("execution.max_step_m=fast", "expected a number"),
        ("sim.scene.fragments=2.5", "integer"),
        ("sim.cables.hysteresis_rad=[1,2]", "list of 6"),
        ("max_step_m", "section.field=value"),
        ("perception.tissue_saturation_width=0", "tissue_saturation_width positive"),
        ("perception.tissue_saturation_split=300", "must be in 0-255"),
        ("sim.scene.healthy_saturation=[150,-1]", "a spread >= 0"),
        ("execution.tissue_min_p=0.3", "tissue_min_p must be from 0.5 to 1"),
        ("planning.camera_fallback_deg=180", "up to below 180"),
    ],
)
def test_bad_overrides_say_what_is_wrong(item, message):
    with pytest.raises(ValueError, match=message):
        with_overrides(Config(), [item])


def test_config_round_trips_to_json():
    import json

    d = json.loads(profile("fast").to_json())
    assert d["profile"] == "fast" and d["sim"]["camera"]["baseline_m"] == 0.0468
