"""The key expressions: one list in code, the same table in the README."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas import TOPICS, alive_key, key, topic
from schemas.topics import readme_table


def test_readme_topic_table_matches_the_code(repo_root: Path) -> None:
    readme = (repo_root / "README.md").read_text()
    start, end = "<!-- topics:start -->", "<!-- topics:end -->"
    assert start in readme and end in readme, "README lacks the topic table markers"
    table = readme.split(start, 1)[1].split(end, 1)[0].strip()
    assert table == readme_table(), "README topic table differs: paste `limitrace topics`"


def test_keys_and_families() -> None:
    assert key("state/ego") == "limitrace/ego/state/ego"
    assert key("state/ego", car="car7") == "limitrace/car7/state/ego"
    assert topic("fleet/health/planner") is TOPICS["fleet/health/{service}"]
    assert alive_key("planner", "0.1.0", "ab12") == "limitrace/ego/fleet/alive/planner/0.1.0/ab12"


def test_unknown_topic_lists_the_known_ones() -> None:
    with pytest.raises(KeyError, match=r"known topics: .*state/ego"):
        topic("state/eog")


def test_design_topics_are_all_present() -> None:
    design = {
        "sim/clock",
        "sim/ground_truth",
        "sim/episode",
        "sim/track",
        "sim/control",
        *(
            f"sensors/{s}"
            for s in (
                "imu",
                "gnss",
                "gnss_heading",
                "lidar_pose",
                "lidar",
                "radar",
                "wheels",
                "optical_speed",
                "tires",
            )
        ),
        "state/ego",
        "state/residuals",
        "state/objects",
        "wm/envelope",
        "wm/prediction",
        "wm/rollout",
        "plan/candidates",
        "plan/trajectory",
        "control/command",
        "control/diagnostics",
        "safety/mode",
        "safety/request",
        "fleet/health/{service}",
        "fleet/active/{service}",
        "fleet/swap",  # added with the hot swap (README, wire contract)
    }
    assert set(TOPICS) == design
