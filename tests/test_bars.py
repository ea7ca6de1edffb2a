"""eval.bars: each bar judged on eval.scenes rows, turning at its threshold and nowhere else."""

from __future__ import annotations

import json
import math

import pytest

from eval import bars


def _row(
    n=100,
    success=100,
    lost=0,
    obstacle=0,
    bystander=0,
    person=0,
    inf=0.95,
    rejoin=math.nan,
    rmse=0.1,
    own=0,
    intimate=(3, 7),
):
    return {
        "n_success": float(success),
        "n_collision:obstacle": float(obstacle),
        "n_collision:bystander": float(bystander),
        "n_collision:person": float(person),
        "n_person_lost": float(lost),
        "n_timeout": float(n - success - lost - obstacle - bystander - person),
        "in_formation_where_fits": inf,
        "rejoin_time_s": rejoin,
        "rmse_alpha_chosen_rad": rmse,
        "collisions_robot_caused": float(own),
        "intimate_entries_robot": float(intimate[0]),
        "intimate_entries_bystander": float(intimate[1]),
    }


def _all_met():
    """Rows on which every bar is met: the expert ahead of each baseline, the learners close."""
    default = {
        ("SideBySide-v0", "mpc-adaptive"): _row(success=90, lost=2, inf=0.9),
        ("SideBySideTurns-v0", "mpc-adaptive"): _row(success=99, rmse=0.15),
        ("SideBySideDoorway-v0", "mpc-adaptive"): _row(success=95, rejoin=3.0),
        ("SideBySideCorridor-v0", "mpc-adaptive"): _row(success=95, rejoin=2.0),
    }
    for env in list({env for env, _ in default}):
        e = default[env, "mpc-adaptive"]
        for base in bars.BASELINES:
            worse = dict(e, in_formation_where_fits=e["in_formation_where_fits"] - 0.01)
            if e["n_success"] < 100:
                worse["n_success"] -= 1
                worse["n_timeout"] += 1
            default[env, base] = worse
        default[env, "dagger"] = dict(
            e, **{"n_collision:obstacle": 2.0, "n_success": e["n_success"] - 2}
        )
    companion = {("SideBySideCrowd-v0", "mpc-adaptive"): _row(success=95)}
    return {"default": default, "companion": companion}


def _verdicts(runs):
    return {b.what: b.met for b in bars.judge(runs)}


def test_every_bar_met_at_its_threshold():
    got = bars.judge(_all_met())
    assert all(b.met is True for b in got), [b for b in got if b.met is not True]
    # One bar per judged figure: 3 SideBySide-v0, 2 companion, 2 per narrow scene, 2 turns,
    # one per baseline, one per learner present.
    assert len(got) == 3 + 2 + 4 + 2 + 3 + 1


@pytest.mark.parametrize(
    ("cond", "env", "policy", "change", "bar"),
    [
        (
            "default",
            "SideBySide-v0",
            "mpc-adaptive",
            {"n_collision:obstacle": 1.0, "n_timeout": -1.0},
            "SideBySide-v0: episodes with a contact",
        ),
        (
            "default",
            "SideBySide-v0",
            "mpc-adaptive",
            {"n_person_lost": 1.0, "n_timeout": -1.0},
            "SideBySide-v0: people lost",
        ),
        (
            "default",
            "SideBySide-v0",
            "mpc-adaptive",
            {"in_formation_where_fits": -0.0001},
            "SideBySide-v0: in formation",
        ),
        (
            "companion",
            "SideBySideCrowd-v0",
            "mpc-adaptive",
            {"n_success": -1.0, "n_timeout": 1.0},
            "SideBySideCrowd-v0, the companion: success",
        ),
        (
            "companion",
            "SideBySideCrowd-v0",
            "mpc-adaptive",
            {"collisions_robot_caused": 1.0},
            "SideBySideCrowd-v0, the companion: contacts the robot causes",
        ),
        (
            "default",
            "SideBySideDoorway-v0",
            "mpc-adaptive",
            {"n_person_lost": 1.0, "n_timeout": -1.0},
            "SideBySideDoorway-v0: passed without a contact",
        ),
        (
            "default",
            "SideBySideCorridor-v0",
            "mpc-adaptive",
            {"n_collision:bystander": 1.0, "n_timeout": -1.0},
            "SideBySideCorridor-v0: passed without a contact",
        ),
        (
            "default",
            "SideBySideDoorway-v0",
            "mpc-adaptive",
            {"rejoin_time_s": 0.01},
            "SideBySideDoorway-v0: time to rejoin (median)",
        ),
        (
            "default",
            "SideBySideTurns-v0",
            "mpc-adaptive",
            {"rmse_alpha_chosen_rad": 0.001},
            "SideBySideTurns-v0: alpha RMSE, chosen side",
        ),
        (
            "default",
            "SideBySideTurns-v0",
            "mpc-adaptive",
            {"n_collision:person": 1.0, "n_timeout": -1.0},
            "SideBySideTurns-v0: episodes with a contact with the person",
        ),
        # A baseline as good as the expert on success (below 100 %) or on formation is not beaten.
        (
            "default",
            "SideBySide-v0",
            "orca",
            {"n_success": 1.0, "n_timeout": -1.0},
            "the expert beats orca on success and formation",
        ),
        (
            "default",
            "SideBySideCorridor-v0",
            "dwa",
            {"in_formation_where_fits": 0.01},
            "the expert beats dwa on success and formation",
        ),
        (
            "default",
            "SideBySideTurns-v0",
            "dagger",
            {"n_collision:person": 1.0, "n_success": -1.0},
            "dagger: episodes with a contact within the expert's + 2",
        ),
    ],
)
def test_each_bar_turns_just_past_its_threshold_and_alone(cond, env, policy, change, bar):
    runs = _all_met()
    row = runs[cond][env, policy]
    for key, d in change.items():
        row[key] += d
    got = _verdicts(runs)
    assert got[bar] is False
    assert [k for k, v in got.items() if v is not True] == [bar]


def test_a_tie_at_every_episode_a_success_counts_as_beaten():
    runs = _all_met()
    d = runs["default"]
    for policy in ("mpc-adaptive", "orca"):
        d["SideBySideTurns-v0", policy].update({"n_success": 100.0, "n_timeout": 0.0})
    bar = "the expert beats orca on success and formation"
    assert _verdicts(runs)[bar] is True  # both 100 of 100: nothing left to beat there
    d["SideBySideTurns-v0", "orca"]["in_formation_where_fits"] = 0.95  # as much as the expert
    assert _verdicts(runs)[bar] is False


def test_missing_rows_are_not_judged_and_say_which_run_gives_them():
    got = bars.judge({"default": {}, "companion": {}})
    assert all(b.met is None for b in got)
    assert all(b.measured.startswith("not measured: eval.scenes") for b in got)
    assert "--companion" in next(b.measured for b in got if "companion" in b.what)


def test_load_runs_by_condition_skips_stress_rows_and_refuses_bad_files(tmp_path):
    def write(name, rows, **flags):
        path = tmp_path / name
        path.write_text(json.dumps({"seeds": [1], "overrides": {}, **flags, "rows": rows}))
        return path

    row = _row()
    a = write("a.json", {"SideBySide-v0/mpc-adaptive": row})
    c = write("c.json", {"SideBySideCrowd-v0/mpc-adaptive": row}, companion=True)
    s = write("s.json", {"SideBySide-v0/mpc-adaptive": row}, invisible_robot=True)
    o = write(
        "o.json", {"SideBySide-v0/mpc-adaptive": row}, overrides={"robot": {"max_speed_mps": 2.0}}
    )
    runs = bars.load_runs([a, c, s, o])
    assert list(runs["default"]) == [("SideBySide-v0", "mpc-adaptive")]
    assert list(runs["companion"]) == [("SideBySideCrowd-v0", "mpc-adaptive")]
    with pytest.raises(ValueError, match="in both .*a.json and .*b.json"):
        bars.load_runs([a, write("b.json", {"SideBySide-v0/mpc-adaptive": row})])
    with pytest.raises(ValueError, match="no such file"):
        bars.load_runs([tmp_path / "none.json"])
    with pytest.raises(ValueError, match="not an eval.scenes row"):
        bars.load_runs([write("x.json", {"SideBySide-v0/mpc": {"n_success": 1.0}})])
    (tmp_path / "t.json").write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        bars.load_runs([tmp_path / "t.json"])


def test_bars_judge_a_real_scenes_run(tmp_path, capsys):
    """eval.scenes --json into eval.bars: the scripted pursuit, held to its slot, hits the
    doorway's wall, and the bars say so from the file."""
    from eval import scenes

    path = tmp_path / "run.json"
    scenes.main(
        [
            "--policies",
            "scripted",
            "--scenes",
            "SideBySideDoorway-v0",
            "--seeds",
            "1",
            "--workers",
            "1",
            "--json",
            str(path),
        ]
    )
    got = {b.what: b for b in bars.main([str(path), "--expert", "scripted"])}
    door = got["SideBySideDoorway-v0: passed without a contact"]
    assert door.met is False and door.measured == "0 of 1"
    assert got["SideBySide-v0: in formation"].met is None
    assert "### The bars: 0 of 1 met" in capsys.readouterr().out
