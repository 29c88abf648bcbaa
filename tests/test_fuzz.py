"""Property-based fuzzing (hypothesis) of the two front doors: the scene loader and the command
line's argument checks. Whatever the values, they raise nothing but EndosimError (or argparse's
exit 2), and a scene that is refused leaves no folder behind. No render is run: an accepted
input is only loaded and checked. Bounded (max_examples) to stay within a few seconds."""

# ruff: noqa: E402   (the imports after importorskip run only when hypothesis is there)
from __future__ import annotations

import dataclasses
import json
import math
import tempfile
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")   # the imports below need it
from hypothesis import HealthCheck, given, settings, strategies as st

import cli
from cli import checks
from endosim import EndosimError, config, format as fmt
from endosim.anatomy_kinds import KINDS
from endosim.validate import validate

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,   # no .hypothesis/ folder
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

PARSER = cli.build_parser()
SECTIONS = {name: [f.name for f in dataclasses.fields(cls)] for name, cls in config._SECTION_TYPES.items()}
SECTIONS["anatomy"] = sorted({f.name for kind in KINDS.values() for f in dataclasses.fields(kind.schema)} | {"kind"})

scalars = st.one_of(
    st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=8),
)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4), max_leaves=8)
keys = st.one_of(st.sampled_from(sorted({k for ks in SECTIONS.values() for k in ks})),
                 st.from_regex(r"[a-z_]{1,8}", fullmatch=True))
tables = st.dictionaries(
    st.one_of(st.sampled_from(sorted(SECTIONS)), st.from_regex(r"[a-z]{1,6}", fullmatch=True)),
    st.dictionaries(keys, values, max_size=4), max_size=3)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)           # a JSON string is a TOML basic string (bad surrogates: refused)
    return "[" + ", ".join(toml_value(x) for x in v) + "]"


def toml_text(data: dict) -> str:
    return "".join(f"[{sec}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in table.items())
                   for sec, table in data.items())


@settings(FUZZ, max_examples=100)
@given(data=tables)
def test_scene_loader_raises_only_endosim_errors(data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(toml_text(data), encoding="utf-8", errors="surrogatepass")
        try:
            cfg = config.load(path)
        except EndosimError as e:
            assert str(e).startswith(str(path)), e          # every scene error names the file
            # refused: the render command refuses it too, before it makes any folder
            out = Path(tmp) / "out"
            args = PARSER.parse_args(["render", "--scene", str(path), "--n", "1", "--out", str(out), "--quiet"])
            checks.check_arguments(args)
            with pytest.raises(EndosimError):
                args.func(args)
            assert not out.exists()
            with pytest.raises(fmt.FormatError):
                validate(out)
            return
        assert isinstance(cfg, config.SceneConfig)
        config.check(cfg, str(path))       # what was accepted passes the checks again


@FUZZ
@given(raw=st.binary(max_size=64))
def test_scene_loader_refuses_any_bytes_with_one_error(raw):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "raw.toml"
        path.write_bytes(raw)
        try:
            config.load(path)
        except EndosimError:
            pass


# -- the command line -------------------------------------------------------------------------

COMMANDS = {name: sub for a in PARSER._actions if hasattr(a, "choices") and isinstance(a.choices, dict)
            for name, sub in a.choices.items()}
SUBPARSERS = {name: sub for name, sub in COMMANDS.items() if name != "import"}
arg_text = st.one_of(
    st.integers(min_value=-(2 ** 70), max_value=2 ** 70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "-64x48", "64x48", "0x0", "100000x100000", "1/2", "cuda", "cuda:7", "cpu", "nan",
                     "-1", "0", "1e309", "a,b,c,d", "1,1,1,1"]),
    st.text(alphabet=st.characters(blacklist_categories=["Cs"], blacklist_characters="\x00"), max_size=12),
)


def options(sub) -> list[str]:
    return [s for a in sub._actions for s in a.option_strings if s.startswith("--") and s != "--help"]


@st.composite
def command_lines(draw):
    name = draw(st.sampled_from(sorted(SUBPARSERS)))
    sub = SUBPARSERS[name]
    argv = [name]
    flags = options(sub)             # upgrade-results has none: its one argument is positional
    for _ in range(draw(st.integers(0, 6)) if flags else 0):
        argv.append(draw(st.sampled_from(flags)))
        if draw(st.booleans()):
            argv.append(draw(arg_text))
    if draw(st.booleans()):
        argv.append(draw(arg_text))      # a positional (or a stray value)
    return argv


@FUZZ
@given(argv=command_lines())
def test_argument_checks_raise_only_endosim_errors_or_exit_2(argv, capsys):
    with tempfile.TemporaryDirectory() as tmp:
        argv = [a.replace("{tmp}", tmp) for a in argv]
        try:
            args = PARSER.parse_args(checks.join_negative_values(argv, PARSER))
        except SystemExit as e:
            assert e.code == 2
            return
        finally:
            capsys.readouterr()
        try:
            checks.check_arguments(args)
        except EndosimError as e:
            assert "\n" not in str(e), e
