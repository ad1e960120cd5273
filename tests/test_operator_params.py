"""The operator's typed parameters (:class:`operator_ecu.params.OperatorParams`): built and
checked once from the plain values, units as field metadata agreeing with the file."""

from __future__ import annotations

import copy
import dataclasses
import math

import pytest

from dbc import parameters
from dbc.workplace import load_workplace
from operator_ecu.model import OperatorModel
from operator_ecu.params import (
    OperatorParams,
    default_document,
    field_document,
    load_operator,
    operator_params,
    plain_values,
)


def test_the_packaged_file_states_the_units_the_model_reads() -> None:
    doc = default_document()
    assert parameters.check_units(OperatorParams, field_document(doc)) == []
    # the [return] table (the field return_) is compared too
    wrong = copy.deepcopy(doc)
    wrong["return"]["carry_height"]["unit"] = "mm"
    assert parameters.check_units(OperatorParams, field_document(wrong)) == [
        "return_.carry_height: file says 'mm', model reads 'm'"
    ]


def test_every_parameter_of_the_file_is_a_typed_field_with_a_unit() -> None:
    doc = default_document()
    p = operator_params(load_operator())
    for table, fields in field_document(doc).items():
        section = getattr(p, table)
        assert {f.name for f in dataclasses.fields(section)} == set(fields), table
        for f in dataclasses.fields(section):
            assert "unit" in f.metadata, f"{table}.{f.name}"


def test_model_code_reads_attributes_of_the_right_type() -> None:
    p = operator_params(load_operator(sets=["style.mode=smooth", "session.cycles=3"]))
    assert p.style.reaction_time == 0.2 and isinstance(p.style.reaction_time, float)
    assert p.style.mode == "smooth" and not p.style.rough
    assert p.session.cycles == 3 and isinstance(p.session.cycles, int)
    assert p.path_control.enabled is False
    assert p.return_.carry_height == 0.6
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.style.reaction_time = 0.0  # type: ignore[misc]


def test_plain_values_round_trip() -> None:
    values = load_operator(sets=["style.mode=smooth"])
    assert plain_values(operator_params(values)) == values


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["approach.decel=inf"], r"operator: approach\.decel = inf m/s\^2 is outside its allowed"),
        (["return.carry_height=nan"], r"operator: return\.carry_height = nan m is outside"),
        (["style.mode=gentle"], r"style\.mode 'gentle' is not one of"),
        (
            ["style.reaction_time=3.0"],
            r"reaction_time = 3\.0 s is outside its allowed range 0\.\.2 s",
        ),
        (
            ["knowledge.hinge_to_rear_axle=0.0"],
            r"knowledge\.hinge_to_rear_axle = 0\.0 m is outside",
        ),
        (["session.cycles=1.5"], r"operator: session\.cycles: expected an integer"),
    ],
)
def test_a_bad_value_is_one_clear_error_at_load_time(sets: list[str], message: str) -> None:
    with pytest.raises(parameters.ConfigError, match=message):
        load_operator(sets=sets)


def test_plain_values_are_checked_when_the_model_is_built() -> None:
    values = load_operator()
    values["filling"] = {**values["filling"], "throttle": "full"}
    with pytest.raises(parameters.ConfigError, match=r"filling\.throttle: expected a number"):
        OperatorModel(values, load_workplace())
    del values["filling"]
    with pytest.raises(parameters.ConfigError, match=r"missing parameter filling"):
        operator_params(values)
    extra = {**load_operator(), "tyres": {"pressure": 1.0}}
    with pytest.raises(parameters.ConfigError, match=r"unknown parameter\(s\) tyres"):
        operator_params(extra)


def test_the_model_takes_typed_or_plain_parameters() -> None:
    values = load_operator()
    typed = operator_params(values)
    site = load_workplace()
    a, b = OperatorModel(values, site), OperatorModel(typed, site)
    assert a.p == b.p == typed
    assert a.params == b.params == values
    assert math.isclose(a.dump_height, site.receiver_height + typed.knowledge.dump_clearance)
