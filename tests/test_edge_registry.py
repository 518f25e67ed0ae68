"""One definition of each idea in the adapter: the method registry, the choice check, the shared CLI options."""

import dataclasses

import pytest

from dpa_edge import cli, demo, transition
from dpa_edge.checks import check_choice
from dpa_edge.evaluation import compare as evaluate
from dpa_edge.evaluation import report
from dpa_edge.generation import methods
from dpa_edge.io import viewer
from dpa_edge.options import MODEL_HELP, SEED_HELP


def test_every_module_reads_the_one_registry():
    assert methods.METHODS == ("mdpa", "mdpa-adam", "linear", "sigmoid", "sine")
    assert cli.METHODS is methods.METHODS and transition.METHODS is methods.METHODS
    assert evaluate.METHODS == ("linear", "sigmoid", "sine", "mdpa", "mdpa-adam")  # the table's order, as before
    assert evaluate.DIAGNOSTIC_METHODS is methods.DIAGNOSTIC_METHODS == ("step",)
    assert evaluate.DEFAULT_MDPA is methods.DEFAULT_MDPA
    assert cli.make_guidance is evaluate.make_guidance is methods.make_guidance
    assert report.LABELS is methods.LABELS and report.EXTRA_ROWS is evaluate.EXTRA_ROWS is methods.EXTRA_ROWS
    assert demo.METHOD_TITLES is viewer.METHOD_TITLES is methods.METHOD_TITLES
    assert set(methods.METHOD_TITLES) == set(methods.METHODS)
    assert set(methods.ALL_METHODS) | {"ground_truth", *methods.EXTRA_ROWS} == set(methods.LABELS)


def test_make_guidance_takes_knobs_or_overrides():
    assert methods.make_guidance("mdpa").config.lam == methods.DEFAULT_MDPA.lam
    assert methods.make_guidance("mdpa", lam=3.0).config.lam == 3.0
    assert methods.make_guidance("mdpa", trust_region=0.0).config.trust_region is None  # <= 0: none
    knobs = {**methods.DEFAULT_MDPA.as_dict(), "lam": 5.0}
    assert methods.make_guidance("sine", 1.5, knobs, "copy").config.lam == 5.0  # the same J for the schedules
    typed = methods.make_guidance("mdpa", mdpa=methods.MDPAOptions(lam=5.0, trust_region=None, junction_weight=1.0))
    assert (typed.config.lam, typed.config.trust_region, typed.config.junction_weight) == (5.0, None, 1.0)
    assert methods.make_guidance("step").config.schedule == "step"
    with pytest.raises(ValueError, match="unknown method 'cubic'; choose one of: mdpa, mdpa-adam, linear"):
        methods.make_guidance("cubic")
    with pytest.raises(cli.UsageError, match="unknown method 'step'"):  # the CLI's methods: no diagnostic rows
        cli.check_method("step")


def test_check_choice_names_the_argument_and_the_choices():
    assert check_choice("split", "train", ("train", "test")) == "train"
    with pytest.raises(ValueError, match=r"`split` must be one of \('train', 'test'\), got 'val'"):
        check_choice("split", "val", ("train", "test"))
    with pytest.raises(ValueError, match="`up` must be one of"):
        check_choice("up", [1, 2], {"y", "z"})  # an unhashable value is refused, not a TypeError


def _help(parser, option):
    return next(a.help for a in parser._actions if option in a.option_strings)


def test_model_seed_and_quiet_mean_the_same_in_every_subcommand():
    subcommands = next(a for a in cli.build_parser()._actions if a.dest == "command").choices
    parsers = {"compare": evaluate.build_parser(), **{n: subcommands[n] for n in ("classes", "transition", "demo")}}
    for name, parser in parsers.items():
        assert _help(parser, "--model") == MODEL_HELP, name
        if name != "classes":
            assert _help(parser, "--seed") == SEED_HELP, name
            assert parser.parse_args([*(["--out", "x"] if name == "transition" else []), "--quiet"]).quiet


def test_mdpa_options_are_typed_and_written_as_their_set_knobs():
    default = methods.DEFAULT_MDPA
    assert isinstance(default, methods.MDPAOptions)
    assert [f.name for f in dataclasses.fields(default)] == [*methods.MDPA_KNOBS, *methods.MDPA_OPTIONAL_KNOBS]
    assert default.as_dict() == {"lam": 10.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        default.lam = 1.0
    knobs = {"lam": 1.0, "energy_weighting": "kl", "trust_region": None, "init": "constant", "prior_weight": 0.3}
    assert methods.MDPAOptions.from_mapping(knobs).as_dict() == knobs  # None kept for the four, set optionals only
    assert methods.mdpa_options({"lam": 3.0}) == dataclasses.replace(default, lam=3.0)  # the rest: the defaults
    assert methods.mdpa_options(None) is default and methods.mdpa_options(default) is default
    with pytest.raises(ValueError, match=r"`mdpa` takes \['energy_weighting', 'init', 'lam', 'trust_region'\] "
                                         r"\(\+ energy_weight, junction_weight, .*\), got \['lr', 'steps'\]"):
        methods.mdpa_options({"lam": 1.0, "lr": 0.1, "steps": 20})
    with pytest.raises(TypeError, match="`mdpa` must be an MDPAOptions or a mapping of its knobs, got float"):
        methods.mdpa_options(0.5)
