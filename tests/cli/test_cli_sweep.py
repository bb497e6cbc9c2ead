"""Every command against bad input: unknown names, wrong types, bad seeds, a study in a non-ASCII folder.

Each case must end with exit 2 and one line on stderr (no traceback), before any pile runs: the study's
runs/ folder stays absent and the LIGGGHTS launcher is replaced by one that fails the test.
"""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from calib.cli import SECTIONS, main
from calib.model.presets import init_study
from calib.sim import runner

FOLDER = "my study ❄ é"
# placeholders for the positional arguments and required options, so each case reaches its one fault
POSITIONAL = {"init": ["new study ❄"], "measure": ["pile ❄.png"], "design": ["ccd"], "fit": ["data ❄.csv"]}
REQUIRED = {
    "--conditions": "conditions ❄.csv",
    "--out": "out ❄.csv",
    "--measurements": "measurements ❄.csv",
    "--add": "sintering",
    "--factors": "A,B",
    "--response": "y",
}
NO_STUDY = {"init", "measure", "design", "fit", "effects", "verify"}  # commands without a required study


def _has_study(cmd: click.Command) -> bool:
    return any("--study" in p.opts for p in cmd.params)


def _args(name: str, study, first: list[str]) -> list[str]:
    """The command line: the faulty option first (processed first), then what the command requires."""
    cmd = main.commands[name]
    args = [name, *POSITIONAL.get(name, []), *first]
    for p in cmd.params:
        if isinstance(p, click.Option) and p.required and p.opts[0] not in first:
            args += [p.opts[0], REQUIRED[p.opts[0]]]
    if _has_study(cmd) and name != "verify":
        args += ["--study", str(study)]
    return args


def _typed(cmd: click.Command) -> list[str]:
    """Options whose values have a type to get wrong (not flags, text or paths)."""
    return [
        p.opts[0]
        for p in cmd.params
        if isinstance(p, click.Option)
        and not p.is_flag
        and not isinstance(p.type, click.Path)
        and p.type.name != "text"
    ]


CASES = []
for _name in sorted(main.commands):
    CASES.append((_name, ["--no-such-option", "1"], "--no-such-option"))
    for _opt in _typed(main.commands[_name]):
        CASES.append((_name, [_opt, "banana"], _opt))
CASES += [
    ("simulate", ["--set", "X9=1"], "X9"),
    ("simulate", ["--set", "X2=banana"], "banana"),
    ("simulate", ["--set", "X2=nan"], "finite"),
    ("simulate", ["--seed", "12"], "prime above 10000"),
    ("simulate", ["--seed", "10008"], "prime above 10000"),
    ("simulate", ["--seed", str(2**31 + 11)], "prime above 10000"),
    ("simulate", ["--seed", "1.5"], "whole number"),
    ("diagnose", ["--free", "X9"], "--free X9"),
    ("calibrate", ["--free", "X9"], "--free X9"),
    ("plan", ["--free", "X0,X0"], "twice"),
    ("extend", ["--free", "X9"], "--free X9"),
    ("ascent", ["--factors", "X9"], "--factors X9"),
    ("calibrate", ["--quick", "--axial", "banana"], "--axial"),
    ("calibrate", ["--quick", "--alpha", "banana"], "--axial"),
    ("calibrate", ["--axial", "face"], "--route paper"),
    ("calibrate", ["--quick"], "--route paper"),
    ("seek", ["--parameter", "X1"], "X1"),
    ("run-ccd", ["--alpha", "1.5"], "--axial"),
    ("design", ["--alpha", "face"], "--axial"),
    ("run-ccd", ["--axial", "-1"], "positive"),
    ("run-pb", ["--alpha", "1.5"], "--alpha"),
    ("diagnose", ["--alpha", "rotatable"], "--alpha"),
    ("diagnose", ["--effects", "nosuch"], "nosuch"),
    ("extend", ["--add", "nosuch"], "nosuch"),
    ("synth", ["--effect", "nosuch=1"], "nosuch"),
    ("synth", ["--noise-deg", "-1"], "--noise-deg"),
    ("synth", ["--noise-deg", "nan"], "--noise-deg"),
    ("synth", ["--seed", "-3"], "--seed"),
    ("synth", ["--pile-seed", "-1"], "--pile-seed"),
    ("scan-cohesion", ["--low-J-m3", "nan"], "--low-J-m3"),
    ("scan-cohesion", ["--high-J-m3", "-5"], "--high-J-m3"),
    ("extend", ["--hint", "inf"], "--hint"),
    ("verify", ["--case", "nosuch"], "nosuch"),
    ("design", ["--centre", "-1"], "--centre"),
]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep") / FOLDER
    init_study(folder, "tiny")
    return folder


@pytest.fixture
def no_piles(monkeypatch, study):
    """Any LIGGGHTS launch fails the test; after it, the study holds no runs/ folder."""

    def refuse(*args, **kwargs):
        raise AssertionError("a pile was started")

    monkeypatch.setattr(runner, "execute", refuse)
    monkeypatch.setattr(runner, "liggghts_binary", refuse)
    yield
    assert not (study / "runs").exists(), "a run folder was created"


def _one_line_error(res, needle: str):
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ") and "Traceback" not in res.output
    assert needle.lower() in lines[0].lower(), lines[0]


@pytest.mark.parametrize(("name", "first", "needle"), CASES, ids=[" ".join(c[:2][1] + [c[0]]) for c in CASES])
def test_bad_input_is_one_line_before_any_pile(study, no_piles, tmp_path, monkeypatch, name, first, needle):
    monkeypatch.chdir(tmp_path)
    _one_line_error(CliRunner().invoke(main, _args(name, study, first)), needle)


def test_every_command_is_swept():
    assert {c[0] for c in CASES} == set(main.commands)


@pytest.mark.parametrize("name", sorted(set(main.commands) - NO_STUDY))
def test_bad_seed_in_the_study_file_stops_every_command(tmp_path, monkeypatch, name):
    folder = tmp_path / FOLDER
    init_study(folder, "tiny")
    p = folder / "study.toml"
    text = p.read_text()
    head, _, tail = text.partition("\nseed = ")
    p.write_text(head + "\nseed = 12" + tail[tail.index("\n") :])
    monkeypatch.setattr(runner, "execute", lambda *a, **k: pytest.fail("a pile was started"))
    monkeypatch.chdir(folder)  # the study of the current folder is the default
    args = [a for a in _args(name, folder, []) if a not in ("--study", str(folder))]
    _one_line_error(CliRunner().invoke(main, args), "[simulation] seed")
    assert not (folder / "runs").exists()


@pytest.mark.parametrize("name", sorted(set(main.commands) - NO_STUDY))
def test_no_study_in_the_current_folder(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    args = [a for a in _args(name, "unused", []) if a not in ("--study", "unused")]
    _one_line_error(CliRunner().invoke(main, args), "no study.toml in the current folder")


def test_non_ascii_folder_init_check_export(tmp_path, monkeypatch):
    folder = tmp_path / FOLDER
    res = CliRunner().invoke(main, ["init", str(folder), "--preset", "tiny"])
    assert res.exit_code == 0, res.output
    text = (folder / "study.toml").read_text()
    assert f'name = "{FOLDER}"' in text and "{{" not in text  # no template residue
    monkeypatch.chdir(folder)
    res = CliRunner().invoke(main, ["check"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, ["export"])
    assert res.exit_code == 0, res.output


def test_help_groups_every_command_once():
    out = CliRunner().invoke(main, ["--help"]).stdout
    listed = [n for _, names in SECTIONS for n in names]
    assert sorted(listed) == sorted(main.commands), set(listed) ^ set(main.commands)
    assert "Other" not in out
    for title, names in SECTIONS:
        assert title in out
        assert all(f"  {n} " in out for n in names)  # each command under its section
    # the sections appear in the order of the work
    assert (
        out.index("Set up a study")
        < out.index("Simulate")
        < out.index("Calibrate to one target angle")
        < out.index("The paper's route, stage by stage")
        < out.index("Tools")
    )


def test_every_option_has_help():
    missing = [
        f"{name} {p.opts[0]}"
        for name, cmd in main.commands.items()
        for p in cmd.params
        if isinstance(p, click.Option) and not (p.help or "").strip()
    ]
    assert not missing, missing


def test_result_files_record_when_they_were_made():
    """compare / diagnose / plan / extend files carry `created_utc`, which the report orders by."""
    import time

    from calib.cli.common import stamped
    from calib.report.loopdata import recorded_time

    data = stamped({"rows": []})
    assert data["created_utc"].endswith("Z") and abs(recorded_time(data) - time.time()) < 60
    assert recorded_time({"rows": []}) is None  # an older file: no time, not the file's mtime
