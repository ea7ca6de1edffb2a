"""Smoke tests of the scripts under eval/: they run on a tiny budget and report real figures."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from agents.scripted import SlotPursuitPolicy
from eval import bench_env, demo


def test_bench_env_quick_reports_positive_figures(capsys):
    res = bench_env.main(["--quick"])
    for beams in (64, 360):
        assert res[f"env_{beams}"]["steps_per_s"] > 100
        assert res[f"lidar_{beams}"]["speedup"] > 0
        # Our caster agrees with pymunk on the env's own scenes.
        assert res[f"lidar_{beams}"]["max_abs_diff_m"] < 1e-9
    assert "steps/s" in capsys.readouterr().out


def test_demo_writes_a_picture(tmp_path):
    res = demo.main(["--env", "SideBySideLine-v0", "--out", str(tmp_path)])
    png = tmp_path / "sidebysideline.png"
    assert png.exists() and png.stat().st_size > 5000
    assert res["steps"] == 600 and not res["collision"]


def test_scripted_policy_holds_the_formation_from_sensors_alone():
    """A sanity check that the task is solvable from the observation: the scripted pursuit
    keeps rho within 10 cm RMS on the line and the 8 (its alpha lags: it has no model)."""
    for env_id in ("SideBySideLine-v0", "SideBySideFigure8-v0"):
        env = gym.make(env_id)
        pol = SlotPursuitPolicy.for_env(env)
        obs, _ = env.reset(seed=0)
        errs = []
        while True:
            obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
            errs.append(info["zeta_error"])
            if term or trunc:
                break
        assert not term
        rmse = np.sqrt(np.mean(np.square(errs), axis=0))
        assert rmse[0] < 0.1 and rmse[1] < 0.35 and math.isfinite(rmse[2])


def test_table1_quick_run_reports_the_paper_metrics(tmp_path):
    from eval import table1

    res = table1.main(
        [
            "--obstacle-seeds",
            "2",
            "--noisy-seeds",
            "1",
            "--workers",
            "1",
            "--no-figures",
            "--json",
            str(tmp_path / "r.json"),
        ]
    )
    line = res["table1_noise_free"]["SideBySideLine-v0/mpc"]
    assert line["rmse_rho_m"] < 0.005 and line["rmse_alpha_rad"] < 0.03
    assert res["obstacles"]["mpc-bd"]["collisions_obstacle"] == 0
    assert (tmp_path / "r.json").exists()


def test_bench_mpc_quick():
    from eval import bench_mpc

    res = bench_mpc.main(["--quick"])
    assert res["20/5"]["steps_per_s"] > 100 and res["20/5"]["fallbacks"] == 0


def test_bench_expert_quick():
    from eval import bench_expert

    res = bench_expert.main(["--quick"])
    assert set(res) == set(bench_expert.POLICIES)
    assert all(r["steps_per_s"] > 0 and r["p99_us"] >= r["median_us"] for r in res.values())


def test_formation_script_judges_the_chosen_side():
    from eval import formation

    res = formation.main(
        ["--scenes", "SideBySideTurns-v0", "--seeds", "1", "--workers", "1"]
    )
    fixed, adaptive = res["SideBySideTurns-v0/mpc-ltv"], res["SideBySideTurns-v0/mpc-adaptive"]
    assert fixed["side_switches"] == 0 and adaptive["side_switches"] >= 2
    assert adaptive["rmse_alpha_chosen_rad"] < fixed["rmse_alpha_chosen_rad"]


def test_bc_vs_dagger_reports_gaps_collisions_and_paired_tests():
    from eval import bc_vs_dagger

    res = bc_vs_dagger.main(["--env", "SideBySideLine-v0", "--seeds", "3", "--workers", "1"])
    assert set(res) >= {"expert", "bc", "dagger", "paired_rho", "paired_alpha"}
    assert res["expert"]["rho_gap_pct"] == 0.0 and res["expert"]["mean_steps"] == 600
    for key in ("bc", "dagger"):
        assert math.isfinite(res[key]["rho"]) and res[key]["collisions"] == 0
    assert 0 <= res["paired_rho"]["dagger_better"] <= 3
    # The paired difference is the difference of the reported means.
    for name in ("rho", "alpha"):
        diff = res["bc"][name] - res["dagger"][name]
        assert abs(res[f"paired_{name}"]["mean_diff"] - diff) < 1e-12


def test_real_walks_on_a_csv_recording_and_a_clear_error_without_data(tmp_path):
    from eval import real_walks

    t = np.arange(80) * 0.25
    (tmp_path / "walk.csv").write_text(
        "t,x,y\n" + "\n".join(f"{a:.6f},{1.1 * a:.6f},{0.5 * np.sin(0.3 * a):.6f}" for a in t)
    )
    res = real_walks.main(
        ["--data", str(tmp_path), "--tracks", "1", "--policies", "mpc", "--workers", "1"]
    )
    row = res["all"]["mpc"]
    assert row["episodes"] == 1 and row["collisions"] == 0
    assert row["rho"] < 0.05 and row["in_formation"] > 0.9
    with pytest.raises(SystemExit):
        real_walks.main(["--data", str(tmp_path / "nothing")])


def test_compare_table_and_figures(tmp_path, monkeypatch):
    from eval import compare

    monkeypatch.setattr(compare, "FIGURES", tmp_path)
    res = compare.main(
        [
            "--seeds",
            "1",
            "--scenarios",
            "SideBySideLine-v0",
            "--policies",
            "pid",
            "mpc",
            "--workers",
            "1",
        ]
    )
    assert set(res) == {"SideBySideLine-v0/pid", "SideBySideLine-v0/mpc"}
    assert res["SideBySideLine-v0/mpc"]["collisions"] == 0
    assert res["SideBySideLine-v0/mpc"]["rmse_rho_m"] < 0.05
    assert (tmp_path / "compare.png").stat().st_size > 0
    assert (tmp_path / "compare_trajectories.png").stat().st_size > 0


def test_bench_collect_runs_every_collector_for_each_expert():
    from eval import bench_collect

    res = bench_collect.main(["--steps", "120", "--expert", "mpc-bd", "pid"])
    assert set(res) == {"mpc-bd", "pid"}
    for r in res.values():
        assert set(r) == {"sync_1", "async_2", "single_1", "pool_2", "pool_2_per_core"}
        assert all(v > 0 for v in r.values())


def test_bench_qp_solves_the_recorded_problems_with_both_backends():
    from eval import bench_qp

    res = bench_qp.main(["--steps", "100"])
    assert res["mpc-bd_ratio"] > 0 and res["mpc_ratio"] > 0
    # Both backends solve the same problems: DAQP every one of the plain MPC's, and the
    # answers agree to OSQP's tolerance.
    assert res["mpc-bd_daqp_failed"] == 0
    assert res["mpc-bd_max_dx"] < 1e-3 and res["mpc_max_dx"] < 0.1


def test_bench_deploy_quick():
    from eval import bench_deploy

    res = bench_deploy.main(["--quick"])
    assert 0 < res["safety_us_median"] and 0 < res["tick_ms_median"] <= res["tick_ms_p99"]
    # The policy runs inside the tick: its time cannot exceed the whole tick's.
    assert 0 < res["policy_ms_median"] <= res["tick_ms_median"]


def test_scenes_script_reports_outcomes_that_add_up(tmp_path):
    import json

    from eval import scenes

    path = tmp_path / "scenes.json"
    res = scenes.main(
        ["--policies", "scripted", "--scenes", "SideBySideDoorway-v0", "SideBySideCrossing-v0",
         "--seeds", "1", "--first-seed", "7", "--workers", "1", "--json", str(path)]
    )
    for key, row in res.items():
        total = sum(row[f"n_{o}"] for o in scenes.OUTCOMES)
        assert total == 1, key
    # --json keeps every row's figures unrounded, with the run's conditions.
    saved = json.loads(path.read_text())
    # (compared as text: NaN, e.g. the rejoin where no narrow place was met, is not == itself)
    assert json.dumps(saved["rows"], sort_keys=True) == json.dumps(res, sort_keys=True)
    assert saved["seeds"] == [7] and set(saved["rows"]) == set(res)
    assert saved["companion"] is False and saved["invisible_robot"] is False
    # Keeping to its slot beside the person, the scripted pursuit hits the wall beside the door.
    assert res["SideBySideDoorway-v0/scripted"]["n_collision:obstacle"] == 1


def test_scenes_companion_flag_reaches_the_env(monkeypatch):
    from eval import scenes

    seen = []
    monkeypatch.setattr(scenes, "rollout", lambda env, pol, seed, kw: seen.append(kw))
    scenes._run(("SideBySideCrowd-v0", "mpc", 3, True, False))
    scenes._run(("SideBySideCrowdReplay-v0", "mpc", 3, True, False))
    scenes._run(("SideBySideCrowd-v0", "mpc", 3, False, False))
    scenes._run(("SideBySideCrossing-v0", "mpc", 3, False, True))
    assert seen == [
        {"person": {"companion": True}},
        {"random_track": True, "person": {"companion": True}},
        None,
        {"crowd": {"see_robot": False}},
    ]


def test_scenes_env_kwargs_merge_over_the_flags_and_reach_the_env(monkeypatch):
    """--env-kwargs: any gym.make overrides, merged over what the flags set (nested mappings
    merge, values replace), in every job; the robot then has the top speed asked for."""
    from eval import scenes

    seen = []
    monkeypatch.setattr(scenes, "rollout", lambda env, pol, seed, kw: seen.append(kw))
    over = scenes._parse_env_kwargs('{"person": {"max_speed_mps": 1.2}, "robot": {"max_speed_mps": 2.0}}')
    scenes._run(("SideBySideCrowd-v0", "mpc", 3, True, False, over))
    scenes._run(("SideBySideCrowdReplay-v0", "mpc", 3, False, True, {"random_track": False}))
    assert seen == [
        {"person": {"companion": True, "max_speed_mps": 1.2}, "robot": {"max_speed_mps": 2.0}},
        {"random_track": False, "crowd": {"see_robot": False}},
    ]
    import gymnasium as gym

    env = gym.make("SideBySideCrowd-v0", **seen[0])
    assert env.unwrapped.cfg.robot.max_speed_mps == 2.0
    assert env.unwrapped.cfg.person.companion and env.unwrapped.cfg.person.max_speed_mps == 1.2
    env.close()


@pytest.mark.parametrize(
    "text, says",
    [
        ("{robot", "is not JSON"),
        ("[1, 2]", "must be a JSON object of gym.make overrides, got list"),
        ('{"robot": {"max_sped_mps": 2.0}}', "Did you mean 'max_speed_mps'?"),
    ],
)
def test_scenes_env_kwargs_are_refused_before_any_episode_with_what_was_wrong(
    text, says, capsys, monkeypatch
):
    from eval import scenes

    ran = []
    monkeypatch.setattr(scenes, "map_jobs", lambda *a, **k: ran.append(a))
    with pytest.raises(SystemExit):
        scenes.main(["--env-kwargs", text, "--scenes", "SideBySideDoorway-v0", "--seeds", "1"])
    err = capsys.readouterr().err
    assert says in err and "--env-kwargs" in err
    assert not ran


def test_scenes_json_into_a_missing_folder_is_refused_before_any_episode(
    tmp_path, capsys, monkeypatch
):
    from eval import scenes

    ran = []
    monkeypatch.setattr(scenes, "map_jobs", lambda *a, **k: ran.append(a))
    target = tmp_path / "no" / "run.json"
    with pytest.raises(SystemExit):
        scenes.main(["--scenes", "SideBySideDoorway-v0", "--seeds", "1", "--json", str(target)])
    assert not ran
    assert f"no folder {target.parent}" in capsys.readouterr().err


def test_scenes_invisible_robot_refuses_scenes_without_a_simulated_crowd(capsys):
    """The stress row changes nothing where nobody could see the robot anyway: asked for one,
    the script says which scenes and what to give instead, before running anything."""
    from eval import scenes

    with pytest.raises(SystemExit):
        scenes.main(["--invisible-robot", "--scenes", "SideBySideCrowd-v0", "SideBySide-v0",
                     "SideBySideCrowdReplay-v0", "--seeds", "1"])
    err = capsys.readouterr().err
    assert "SideBySide-v0, SideBySideCrowdReplay-v0" in err and "crowd scenes only" in err


def test_an_invisible_robot_changes_the_crowds_walk():
    """The bystanders of the crossing scene walk round the robot; with --invisible-robot they
    walk as if it were not there: the same seed, another episode."""
    from eval import scenes

    def nearest(invisible):
        ep = scenes._run(("SideBySideCrossing-v0", "scripted", 1000, False, invisible))
        return ep.metrics["min_bystander_distance_m"], ep.metrics["steps"]

    assert nearest(False) == nearest(False)  # the same episode again, to the bit
    assert nearest(True) != nearest(False)


def test_the_contract_only_env_has_the_envs_observation_and_info_layout():
    """eval.bench_env times the Gymnasium contract alone with _ContractOnly: it must build the
    env's own observation and info (keys, shapes, dtypes), fresh each step."""
    from eval.bench_env import _ContractOnly, make_env

    real = make_env(64)
    real.reset(seed=1)
    obs, _, _, _, info = real.step(np.zeros(2, np.float32))
    contract = _ContractOnly(64)
    contract.reset(seed=1)
    o1, _, _, _, i1 = contract.step(np.zeros(2, np.float32))
    o2, _, _, _, i2 = contract.step(np.zeros(2, np.float32))
    assert o1.keys() == obs.keys() and i1.keys() == info.keys()
    for k in obs:
        assert (o1[k].shape, o1[k].dtype) == (obs[k].shape, obs[k].dtype), k
        assert o1[k] is not o2[k]  # fresh arrays, as the env returns
    for k, v in info.items():
        assert type(i1[k]) is type(v), k
        if isinstance(v, np.ndarray):
            assert i1[k].shape == v.shape and i1[k] is not i2[k], k
    assert contract.observation_space.contains(o1)


def test_coasting_script_compares_the_prediction_with_the_truth(capsys):
    """eval.coasting on one corridor episode where the EMTM loses the person: a row with
    coasting steps, most of them predicted from the scan, nearer the truth than the straight
    line (measured with the rejoin that steps out: 29 steps, all from the scan, 0.018 m
    against 0.20 m, medians; before it, 91 steps, 0.027 m against 0.53 m)."""
    from eval import coasting

    coasting.main(["--scenes", "SideBySideCorridor-v0", "--seeds", "1", "--first-seed", "1008",
                   "--workers", "1"])
    row = next(line for line in capsys.readouterr().out.splitlines()
               if line.startswith("| SideBySideCorridor-v0"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    steps, share = int(cells[1]), float(cells[2].rstrip(" %"))
    err, line = float(cells[3].split("/")[0]), float(cells[4].split("/")[0])
    assert steps > 20 and share > 50.0
    assert err < 0.1 < line


def test_pillar_script_judges_the_passage_of_one_pillar():
    """eval.pillar on the pillar straight on the robot's path, one seed: the expert keeps
    clear of it and, with its rows round the point it has passed and the cut-off's look-ahead,
    is in formation for part of the passage and never stops (measured, 2026-12-24: 60 % of
    the window, lowest speed 0.67 m/s; before both, 29 % and a standstill, 0.00 m/s; with the
    person's own slack, 2026-12-24: 59 % and 0.24 m/s)."""
    from eval import pillar

    res = pillar.main(["--policies", "mpc-adaptive", "--offsets", "0.0", "--seeds", "1",
                       "--workers", "1"])
    m = res["mpc-adaptive/+0.0"]
    assert m["collided"] == 0 and m["min_clearance_m"] > 0.05
    assert 0.4 < m["in_formation"] < 1.0 and m["min_speed_mps"] > 0.15
    assert res["mpc-adaptive/all"]["in_formation"] == m["in_formation"]


def test_handover_script_replays_a_learners_loss_with_the_expert_taking_over(capsys):
    """eval.handover on `SideBySide-v0` seed 1007, where the shipped DAgger loses the person
    after a detour (measured 2026-12-25: at 16.7 s, the network asking for no speed 2.5-3.9 m
    behind): handed to the expert 3 s before, the person is kept. Taking over from the start
    is the expert's own episode, run here by a plain loop."""
    from agents import make_policy
    from eval import handover

    res = handover.main(["--seeds", "1", "--first-seed", "1007", "--before-s", "3",
                         "--workers", "1"])
    (ep,) = res["episodes"]
    assert ep["lost"] and 10.0 < ep["t_s"] < 25.0
    assert not ep["replays"][3.0]["lost"]
    out = capsys.readouterr().out
    assert "loses the person in 1 of 1 episodes" in out and "| 3 | 0 of 1 |" in out

    env = gym.make("SideBySide-v0")
    expert = make_policy("mpc-adaptive", env)
    obs, info = env.reset(seed=1007)
    expert.reset(1007)
    while True:
        obs, _, terminated, truncated, info = env.step(expert.predict(obs)[0])
        if terminated or truncated:
            break
    own = handover.replay("SideBySide-v0", "dagger", "mpc-adaptive", 1007, 0.0)
    assert own == {"t_s": float(info["t_s"]), "lost": bool(info["person_lost"]),
                   "hit": info.get("collision_with")}
    with pytest.raises(SystemExit):
        handover.main(["--before-s", "0"])
    assert "every --before-s > 0" in capsys.readouterr().err
