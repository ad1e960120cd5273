"""Study files: parsing, the designs and their variants, keys, and refusals (no sessions)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from dbc.errors import BadInput
from loaderbus.study import builtin, metrics, spec


def parse(text: str) -> spec.Study:
    return spec.parse(tomllib.loads(text), source="test.toml", default_name="t")


def test_a_grid_of_lists_and_ranges_is_the_full_factorial_in_order() -> None:
    s = parse(
        """
        [study]
        cycles = 2
        [vary]
        "layout.b" = [8.0, 12.0]
        "lift_control.scale" = { range = [0.5, 1.0], num = 3 }
        "style.mode" = ["rough", "smooth"]
        """
    )
    vs = spec.variants(s)
    assert len(vs) == 12
    assert [v.index for v in vs] == list(range(12))
    assert vs[0].params == {"layout.b": 8.0, "lift_control.scale": 0.5, "style.mode": "rough"}
    assert vs[-1].params == {"layout.b": 12.0, "lift_control.scale": 1.0, "style.mode": "smooth"}
    v = vs[3]
    assert v.config["workplace"]["layout"]["b"] == 8.0
    assert v.config["plant"]["lift_control"]["scale"] == 0.75
    assert v.config["operator"]["style"]["mode"] == "smooth"
    assert len({v.key for v in vs}) == 12
    assert s.max_time == spec.default_max_time(2)


def test_a_stepped_range_has_no_float_noise() -> None:
    s = parse('[vary]\n"lift_control.scale" = { range = [0.4, 1.0], step = 0.2 }')
    assert s.parameters[0].values == (0.4, 0.6, 0.8, 1.0)


def test_scale_multiplies_every_key_and_keys_move_together() -> None:
    s = parse(
        """
        [vary]
        torque = { keys = ["engine.torque_curve_nm"], scale = true, values = [0.5] }
        art = { keys = ["chassis.articulation_max", "knowledge.max_articulation"], values = [32.0] }
        """
    )
    (v,) = spec.variants(s)
    base = spec.scenario.defaults()
    assert v.config["plant"]["engine"]["torque_curve_nm"] == [
        x * 0.5 for x in base.plant["engine"]["torque_curve_nm"]
    ]
    assert v.config["plant"]["chassis"]["articulation_max"] == 32.0
    assert v.config["operator"]["knowledge"]["max_articulation"] == 32.0
    assert v.params == {"torque": 0.5, "art": 32.0}


def test_base_tables_scenario_sets_and_explicit_variants_combine(tmp_path: Path) -> None:
    (tmp_path / "base.toml").write_text("[workplace.layout]\na = 12.0\n")
    (tmp_path / "s.toml").write_text(
        """
        [study]
        scenario = "base.toml"
        set = ["style.reaction_time=0.3"]
        [plant.lift_control]
        scale = 0.8
        [vary]
        "layout.b" = [9.0, 11.0]
        [[variant]]
        name = "rough"
        [[variant]]
        name = "smooth"
        set = ["style.mode=smooth"]
        """
    )
    s = spec.load(tmp_path / "s.toml")
    assert s.name == "s"
    vs = spec.variants(s, extra_sets=["layout.a=13.0"])
    assert [(v.name, v.params["layout.b"]) for v in vs] == [
        ("rough", 9.0),
        ("rough", 11.0),
        ("smooth", 9.0),
        ("smooth", 11.0),
    ]
    for v in vs:
        assert v.config["workplace"]["layout"]["a"] == 13.0  # the command line wins
        assert v.config["plant"]["lift_control"]["scale"] == 0.8
        assert v.config["operator"]["style"]["reaction_time"] == 0.3
    assert vs[2].config["operator"]["style"]["mode"] == "smooth"


@pytest.mark.parametrize("design, samples", [("lhs", 10), ("sobol", 16)])
def test_samples_are_seeded_inside_their_intervals_and_levels(design: str, samples: int) -> None:
    text = f"""
        [study]
        design = "{design}"
        samples = {samples}
        seed = 3
        [vary]
        "layout.b" = {{ range = [7.0, 18.0] }}
        "style.mode" = ["rough", "smooth"]
        "receiver.passes" = {{ range = [1, 6] }}
        """
    a, b = spec.variants(parse(text)), spec.variants(parse(text))
    assert [v.key for v in a] == [v.key for v in b]
    assert len(a) == samples
    bs = [v.params["layout.b"] for v in a]
    assert all(7.0 <= x <= 18.0 for x in bs)
    assert len(set(bs)) == samples
    assert {v.params["style.mode"] for v in a} == {"rough", "smooth"}
    # an integer parameter gets integers
    assert all(isinstance(v.config["workplace"]["receiver"]["passes"], int) for v in a)
    other = spec.variants(parse(text.replace("seed = 3", "seed = 4")))
    assert [v.key for v in other] != [v.key for v in a]


def test_replicates_draw_the_same_values_for_every_design_point() -> None:
    s = parse(
        """
        [study]
        replicates = 3
        seed = 5
        [vary]
        "layout.b" = [9.0, 11.0]
        [replicate]
        "style.reaction_time" = { uniform = [0.15, 0.3] }
        "style.mode" = { choice = ["rough", "smooth"] }
        """
    )
    vs = spec.variants(s)
    assert len(vs) == 6
    first = [v.draws for v in vs[:3]]
    assert first == [v.draws for v in vs[3:]]  # common random numbers across points
    assert len({d["style.reaction_time"] for d in first}) == 3
    assert all(0.15 <= d["style.reaction_time"] <= 0.3 for d in first)
    assert vs[1].config["operator"]["style"]["reaction_time"] == first[1]["style.reaction_time"]


def test_the_key_is_the_whole_configuration() -> None:
    cfg = spec.scenario.defaults().to_dict()
    k = spec.config_key(cfg, 1, 90.0)
    assert k == spec.config_key(spec.scenario.defaults().to_dict(), 1, 90.0)
    assert k != spec.config_key(cfg, 2, 90.0)
    assert k != spec.config_key(cfg, 1, 91.0)
    cfg["operator"]["style"]["reaction_time"] = 0.21
    assert k != spec.config_key(cfg, 1, 90.0)


@pytest.mark.parametrize(
    "text, words",
    [
        ("[stuudy]\ncycles = 1", "unknown table"),
        ("[study]\ncycle = 1", "unknown key"),
        ("[study]\ncycles = 0", "at least 1"),
        ('[study]\ndesign = "random"', "design"),
        ('[study]\ndesign = "lhs"\n[vary]\n"layout.b" = { range = [1.0, 2.0] }', "samples"),
        ('[study]\ndesign = "sobol"\nsamples = 10\n[vary]\n"layout.b" = [1.0]', "powers of 2"),
        ('[vary]\n"layout.b" = { range = [1.0, 2.0] }', "num = N or step"),
        ('[vary]\n"layout.bb" = [1.0]', "layout.bb"),
        ('[vary]\n"nosuch.key" = [1.0]', "nosuch"),
        ('[vary]\n"layout.b" = ["far"]', "expected a number"),
        ("[study]\nreplicates = 2", "deterministic"),
        ('[study]\nmetrics = ["tonnes_per_fortnight"]', "unknown metric"),
        ('[study]\ncolour = "layout.a"\n[vary]\n"layout.b" = [1.0]', "not a varied"),
        ('[vary]\nx = { keys = ["layout.b"], scale = true, values = ["two"] }', "scale factor"),
    ],
)
def test_a_bad_study_file_is_one_clear_bad_input(text: str, words: str) -> None:
    with pytest.raises(BadInput, match=words):
        spec.variants(parse(text))


def test_a_missing_study_file_is_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BadInput, match="no such study file"):
        spec.load(tmp_path / "nope.toml")


def test_the_metric_catalogue_follows_the_summary_and_the_indicators() -> None:
    names = metrics.catalogue()
    for m in (
        "productivity_tph",
        "control_effort",
        "totals.tonnes_per_hour",
        "cycle.reversing_point.x_m",
        "cycle.arrival.bucket_height_m",
        "cycle.fuel_l",
        "session.sim_time_s",
    ):
        assert m in names
    assert "cycle.phases" not in names and "cycle.index" not in names
    assert set(metrics.DEFAULT) <= set(names)


@pytest.mark.parametrize("name", builtin.NAMES)
def test_the_built_in_studies_parse(name: str) -> None:
    s = builtin.load(name)
    vs = spec.variants(s)
    assert vs and all(not math.isnan(s.max_time) for _ in vs)
    if name != "robustness":
        assert len(vs) == 2 and s.overlay == (0, 1)
