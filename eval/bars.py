"""The scene expert's bars (the expert issue's "what it must show") judged on measured runs.

Run:  python -m eval.scenes --policies mpc-adaptive orca social-force dwa dagger \\
          --scenes SideBySide-v0 SideBySideTurns-v0 ... --seeds 100 --first-seed 1000 --json all.json
      python -m eval.scenes --policies mpc-adaptive --scenes SideBySideCrowd-v0 ... --companion \\
          --seeds 100 --first-seed 1000 --json companion.json
      python -m eval.bars all.json companion.json         (prints one row per bar)

It reads the ``--json`` files of :mod:`eval.scenes` and runs no episode: each bar is judged on
the rows there, and a bar whose rows are missing says which run gives them. Rows measured with
``--env-kwargs`` overrides, or with the robot invisible to the crowd (a stress row, no bar),
judge nothing. Table I, the real walkers and the speed bars have their own scripts
(``eval.table1``, ``eval.real_walks``, ``eval.bench_expert``, ``eval.bench_collect``) and are
not judged here.

The figures: "episodes with a contact" are the episodes that ended in a collision of any kind
(the outcome table's three collision columns); "in formation" is the share of the steps where
the formation fits, against the side the controller chose, averaged over the episodes; "passed"
is an episode without a contact and without the person lost; alpha's RMSE is against the
chosen side, averaged over the episodes.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

from eval import scenes
from eval.common import cli

EXPERT = "mpc-adaptive"
BASELINES = ("orca", "social-force", "dwa")
LEARNERS = ("dagger", "dagger-takeover", "bc")
NARROW = ("SideBySideDoorway-v0", "SideBySideCorridor-v0")
#: The row keys of eval.scenes' outcome counts, and of its three collision classes.
OUTCOMES = tuple(f"n_{o}" for o in scenes.OUTCOMES)
COLLISIONS = tuple(k for k in OUTCOMES if k.startswith("n_collision:"))


@dataclass(frozen=True)
class Bar:
    """One judged bar: what, the target, the measured figure and whether it is met."""

    what: str
    target: str
    measured: str
    met: bool | None  # None: not measured (``measured`` says what run gives it)


Rows = dict[tuple[str, str], dict[str, float]]


def load_runs(paths: list[Path]) -> dict[str, Rows]:
    """The rows of the given ``eval.scenes --json`` files by condition: ``"default"`` (the
    indifferent person) and ``"companion"``; rows with overrides or the invisible robot are
    left out. The same scene and policy in two files of one condition is refused."""
    runs: dict[str, Rows] = {"default": {}, "companion": {}}
    seen: dict[tuple[str, str, str], Path] = {}
    for path in paths:
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ValueError(
                f"{path}: no such file (write one with python -m eval.scenes --json FILE)"
            ) from None
        except json.JSONDecodeError as e:
            raise ValueError(
                f"{path}: not JSON ({e}); give the files of python -m eval.scenes --json"
            ) from None
        if not isinstance(data, dict) or not isinstance(data.get("rows"), dict):
            raise ValueError(f"{path}: no 'rows': not a file of python -m eval.scenes --json")
        if data.get("overrides") or data.get("invisible_robot"):
            continue
        cond = "companion" if data.get("companion") else "default"
        for key, row in data["rows"].items():
            env, _, policy = key.partition("/")
            missing = [k for k in OUTCOMES if k not in row]
            if not policy or missing:
                raise ValueError(
                    f"{path}: row {key!r} is not an eval.scenes row (no {missing or 'policy'})"
                )
            if (cond, env, policy) in seen:
                raise ValueError(
                    f"{env} / {policy} ({cond}) is in both {seen[cond, env, policy]} and {path}: "
                    "give each row once"
                )
            seen[cond, env, policy] = Path(path)
            runs[cond][env, policy] = row
    return runs


def _n(row: dict[str, float]) -> int:
    return int(round(sum(row[k] for k in OUTCOMES)))


def _contacts(row: dict[str, float]) -> int:
    return int(round(sum(row[k] for k in COLLISIONS)))


def _pct(x: float) -> str:
    return "nan" if math.isnan(x) else f"{100 * x:.1f} %"


def _missing(what: str, target: str, run: str) -> Bar:
    return Bar(what, target, f"not measured: {run}", None)


def judge(runs: dict[str, Rows], expert: str = EXPERT) -> list[Bar]:
    """Every bar that the scene runs can judge, in the issue's order."""
    default, companion = runs["default"], runs["companion"]
    bars: list[Bar] = []
    sbs = default.get(("SideBySide-v0", expert))
    need = f"eval.scenes --policies {expert} --scenes SideBySide-v0"
    if sbs is None:
        bars += [
            _missing(f"SideBySide-v0: {w}", t, need)
            for w, t in (
                ("episodes with a contact", "0"),
                ("people lost", "<= 2"),
                ("in formation", ">= 90 %"),
            )
        ]
    else:
        n = _n(sbs)
        bars.append(
            Bar(
                "SideBySide-v0: episodes with a contact",
                "0",
                f"{_contacts(sbs)} of {n}",
                _contacts(sbs) == 0,
            )
        )
        lost = int(sbs["n_person_lost"])
        bars.append(
            Bar("SideBySide-v0: people lost", "<= 2 in 100", f"{lost} of {n}", lost <= 2 * n / 100)
        )
        inf = sbs["in_formation_where_fits"]
        bars.append(Bar("SideBySide-v0: in formation", ">= 90 %", _pct(inf), inf >= 0.9))
    crowd = sorted(env for env, pol in companion if pol == expert)
    if not crowd:
        bars.append(
            _missing(
                "crowd scenes with the companion: success",
                ">= 95 %",
                f"eval.scenes --policies {expert} --companion --scenes <the crowd scenes>",
            )
        )
    for env in crowd:
        row = companion[env, expert]
        n, ok = _n(row), row["n_success"] / _n(row)
        own = int(row["collisions_robot_caused"])
        bars.append(
            Bar(
                f"{env}, the companion: success",
                ">= 95 %",
                f"{_pct(ok)} ({int(row['n_success'])} of {n})",
                ok >= 0.95,
            )
        )
        bars.append(
            Bar(
                f"{env}, the companion: contacts the robot causes",
                "0",
                f"{own} ({int(row['intimate_entries_robot'])} intimate-space entries by the robot, "
                f"{int(row['intimate_entries_bystander'])} by bystanders)",
                own == 0,
            )
        )
    for env in NARROW:
        nrow = default.get((env, expert))
        if nrow is None:
            bars.append(
                _missing(f"{env}: passed without a contact", "100 %", f"eval.scenes --scenes {env}")
            )
            continue
        n = _n(nrow)
        passed = n - _contacts(nrow) - int(nrow["n_person_lost"])
        bars.append(
            Bar(f"{env}: passed without a contact", "100 %", f"{passed} of {n}", passed == n)
        )
        rj = nrow["rejoin_time_s"]
        bars.append(
            Bar(
                f"{env}: time to rejoin (median)",
                "<= 3 s",
                "no narrow place" if math.isnan(rj) else f"{rj:.1f} s",
                None if math.isnan(rj) else rj <= 3.0,
            )
        )
    turns = default.get(("SideBySideTurns-v0", expert))
    if turns is None:
        bars.append(
            _missing(
                "SideBySideTurns-v0: alpha RMSE, chosen side",
                "<= 0.15 rad",
                "eval.scenes --scenes SideBySideTurns-v0",
            )
        )
    else:
        a = turns["rmse_alpha_chosen_rad"]
        bars.append(
            Bar(
                "SideBySideTurns-v0: alpha RMSE, chosen side",
                "<= 0.15 rad",
                f"{a:.3f} rad",
                a <= 0.15,
            )
        )
        hit = int(turns["n_collision:person"])
        bars.append(
            Bar(
                "SideBySideTurns-v0: episodes with a contact with the person",
                "0",
                f"{hit} of {_n(turns)}",
                hit == 0,
            )
        )
    expert_scenes = sorted(env for env, pol in default if pol == expert)
    for base in BASELINES:
        shared = [env for env in expert_scenes if (env, base) in default]
        if not shared:
            bars.append(
                _missing(
                    f"the expert beats {base} on success and formation",
                    "every scene",
                    f"eval.scenes --policies {expert} {base}",
                )
            )
            continue
        short = []
        for env in shared:
            e, b = default[env, expert], default[env, base]
            n = _n(e)
            more = e["n_success"] > b["n_success"] or e["n_success"] == n == b["n_success"]
            closer = e["in_formation_where_fits"] > b["in_formation_where_fits"]
            if not (more and closer):
                short.append(
                    f"{env} (success {int(e['n_success'])} vs {int(b['n_success'])}, in formation "
                    f"{_pct(e['in_formation_where_fits'])} vs {_pct(b['in_formation_where_fits'])})"
                )
        text = "; ".join(short) if short else f"beaten in all {len(shared)}"
        bars.append(
            Bar(
                f"the expert beats {base} on success and formation",
                f"every scene ({len(shared)} measured)",
                text,
                not short,
            )
        )
    for learner in LEARNERS:
        shared = [env for env in expert_scenes if (env, learner) in default]
        if not shared:
            continue
        over = [
            f"{env} ({_contacts(default[env, learner])} vs {_contacts(default[env, expert])})"
            for env in shared
            if _contacts(default[env, learner]) > _contacts(default[env, expert]) + 2
        ]
        bars.append(
            Bar(
                f"{learner}: episodes with a contact within the expert's + 2",
                f"every scene ({len(shared)} measured)",
                "; ".join(over) if over else f"within in all {len(shared)}",
                not over,
            )
        )
    return bars


def table(bars: list[Bar]) -> str:
    lines = ["| bar | target | measured | met |", "| --- | --- | --- | --- |"]
    verdict = {True: "yes", False: "**no**", None: "-"}
    lines += [f"| {b.what} | {b.target} | {b.measured} | {verdict[b.met]} |" for b in bars]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[Bar]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("runs", nargs="+", type=Path, help="JSON files of python -m eval.scenes --json")
    p.add_argument(
        "--expert", default=EXPERT, help="the policy judged as the expert (default %(default)s)"
    )
    a = p.parse_args(argv)
    try:
        runs = load_runs(a.runs)
    except ValueError as e:
        p.error(str(e))
    if not any(runs.values()):
        p.error("no row to judge: every file was measured with --env-kwargs or --invisible-robot")
    bars = judge(runs, a.expert)
    met = sum(b.met is True for b in bars)
    judged = sum(b.met is not None for b in bars)
    print(f"\n### The bars: {met} of {judged} met\n")
    print(table(bars))
    return bars


if __name__ == "__main__":
    cli(main, "eval.bars")
