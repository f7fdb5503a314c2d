"""The settings bridge (services/runtime/settings.py): one option per field, and back."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from benchmarks.report import PlotReportSettings
from services.runtime.settings import add_settings_args, field_comments, settings_from_args


@dataclass(frozen=True)
class _Settings:
    horizon_s: float = 3.0  # [s] prediction horizon
    laps: int = 2  # measured laps
    lidar: bool = False  # draw the sweep
    browser: bool = True  # a headless chromium
    lever: tuple[float, float, float] = (0.5, 0.0, 1.1)  # [m] LiDAR, body frame
    seeds: tuple[int, ...] = (0, 1)  # scenarios
    mode: Literal["estimate", "ground_truth"] = "estimate"  # what the car drives on
    name: str = field(
        default="cilqr", metadata={"choices": ("cilqr", "osqp_mpc")}
    )  # controller by name
    log: str | None = None  # write the output here
    out: Path | None = None  # figure path

    def __post_init__(self) -> None:
        if not self.horizon_s > 0:
            raise ValueError(f"--horizon-s must be > 0, not {self.horizon_s}")


def _parser(cls: type = _Settings) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tool")
    add_settings_args(p, cls)
    return p


def _action(p: argparse.ArgumentParser, flag: str) -> argparse.Action:
    (a,) = [a for a in p._actions if flag in a.option_strings]
    return a


def test_defaults_round_trip() -> None:
    assert settings_from_args(_Settings, _parser().parse_args([])) == _Settings()


def test_float_with_its_unit_in_the_help() -> None:
    p = _parser()
    a = _action(p, "--horizon-s")
    assert a.type is float and a.help == "[s] prediction horizon (default: 3.0)"
    assert settings_from_args(_Settings, p.parse_args(["--horizon-s", "1.5"])).horizon_s == 1.5


def test_int() -> None:
    st = settings_from_args(_Settings, _parser().parse_args(["--laps", "5"]))
    assert st.laps == 5 and isinstance(st.laps, int)


def test_bool_has_a_yes_and_a_no_form() -> None:
    p = _parser()
    assert settings_from_args(_Settings, p.parse_args(["--lidar"])).lidar is True
    assert settings_from_args(_Settings, p.parse_args(["--no-browser"])).browser is False
    assert settings_from_args(_Settings, p.parse_args(["--no-lidar"])).lidar is False


def test_tuples_take_nargs_and_come_back_as_tuples() -> None:
    p = _parser()
    assert _action(p, "--lever").nargs == 3 and _action(p, "--seeds").nargs == "+"
    st = settings_from_args(_Settings, p.parse_args(["--lever", "1", "2", "3", "--seeds", "7"]))
    assert st.lever == (1.0, 2.0, 3.0) and st.seeds == (7,)
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["--lever", "1", "2"])
    assert exc.value.code == 2


def test_literal_and_registry_names_are_choices() -> None:
    p = _parser()
    assert _action(p, "--mode").choices == ["estimate", "ground_truth"]
    assert _action(p, "--name").choices == ["cilqr", "osqp_mpc"]
    assert settings_from_args(_Settings, p.parse_args(["--name", "osqp_mpc"])).name == "osqp_mpc"
    for argv in (["--mode", "nonsense"], ["--name", "nonsense"]):
        with pytest.raises(SystemExit) as exc:
            p.parse_args(argv)
        assert exc.value.code == 2


def test_optional_paths_default_to_none() -> None:
    p = _parser()
    assert _action(p, "--out").metavar == "PATH"
    st = settings_from_args(_Settings, p.parse_args(["--out", "a/b.png", "--log", "x.log"]))
    assert st.out == Path("a/b.png") and st.log == "x.log"


def test_a_bad_value_is_argparse_s_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(["--laps", "two"])
    assert exc.value.code == 2
    assert "invalid int value: 'two'" in capsys.readouterr().err


def test_a_value_post_init_rejects_ends_with_its_message(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = _parser().parse_args(["--horizon-s", "0"])
    with pytest.raises(SystemExit) as exc:
        settings_from_args(_Settings, args)
    assert exc.value.code == 2
    assert "error: --horizon-s must be > 0, not 0.0" in capsys.readouterr().err


@dataclass(frozen=True)
class _Bench(PlotReportSettings):
    seconds: float = 20.0  # [s] length of the run


def test_inherited_report_options_come_last_with_their_help() -> None:
    p = _parser(_Bench)
    flags = [a.option_strings[0] for a in p._actions if a.option_strings][1:]  # not --help
    assert flags == ["--seconds", "--json", "--doc", "--plots"]
    assert field_comments(_Bench)["json"] == "write the summary here (flat JSON)"
    assert settings_from_args(_Bench, p.parse_args([])) == _Bench()
