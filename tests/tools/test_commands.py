"""What the commands do for a user: refusals that explain, figures, tables, recorded settings."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hfnav.planner.grid import OccupancyGrid, save_ros_map
from hfnav.planner.learn import CONVERGED_REASONS
from hfnav.sim.assist import AssistSettings, build_assistant
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario
from hfnav.tools import bench
from tests.conftest import SCENARIOS
from tests.sim.test_assist import ROOM, _against_the_south_wall
from tests.sim.test_rerun_log import contents
from tests.tools.test_cli_errors import GRID, assert_bad_input, hfnav

DEMO = "# hfnav demonstration\nt_s,x_m,y_m,yaw_rad\n0,2.5,1.5,0\n1,3.5,1.5,0\n2,3.5,4.5,0\n"


def test_a_demonstration_that_stops_short_of_the_goal_is_refused_naming_the_distance(tmp_path):
    (tmp_path / "demo.csv").write_text(DEMO)
    (tmp_path / "tiny.toml").write_text(GRID + '\n[[demos]]\nfile = "demo.csv"\n')
    out = tmp_path / "p.npz"
    proc = hfnav("learn", tmp_path / "tiny.toml", "--out", out)
    # It ends at (3.5, 4.5) m; the goal cell's centre is (7.5, 2.5) m: 4.47 m away.
    assert_bad_input(proc, "demo.csv", "ends 4.47 m from the nearest goal", "--accept-incomplete")
    assert not out.exists()
    proc = hfnav("learn", tmp_path / "tiny.toml", "--out", out, "--accept-incomplete")
    assert proc.returncode == 0, proc.stderr
    assert "warning" in proc.stderr and "4.47 m" in proc.stderr and out.exists()


def test_field_draws_a_figure(tmp_path):
    occ = np.zeros((20, 30), bool)
    occ[5:15, 12] = True
    save_ros_map(OccupancyGrid(occ, 0.1), tmp_path / "m.yaml")
    png = tmp_path / "f.png"
    proc = hfnav("field", tmp_path / "m.yaml", "--goal-xy-m", "2.5", "1.0", "--png", png, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["png"] == str(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_run_table_names_the_end_reason_and_the_inflation_used(tmp_path):
    text = (SCENARIOS / "paper_five_goals.toml").read_text().replace("timeout_s = 120.0", "timeout_s = 2.0")
    (tmp_path / "short.toml").write_text(text)
    proc = hfnav("run", tmp_path / "short.toml", "--out", tmp_path / "o", "--no-learn")
    assert proc.returncode == 1
    header, row = proc.stdout.splitlines()[1:3]
    assert "end" in header.split() and "timeout" in row.split()
    report = json.loads((tmp_path / "o" / "paper_five_goals.json").read_text())
    assert report["episodes"][0]["end_reason"] == "timeout" and report["grid"]["inflation_m"] == 0.0


def test_an_explicit_zero_inflation_is_the_one_used_and_reported(tmp_path):
    text = (SCENARIOS / "gallery.toml").read_text().replace("[grid]\n", "[grid]\ninflate_m = 0.0\n", 1)
    text = text.replace('file = "demos/', f'file = "{SCENARIOS}/demos/')
    (tmp_path / "g.toml").write_text(text)
    problem = build_problem(load_scenario(tmp_path / "g.toml"))
    assert problem.inflation_m == 0.0
    np.testing.assert_array_equal(problem.cspace.occupied, problem.grid.occupied)
    assert build_problem(load_scenario(SCENARIOS / "gallery.toml")).inflation_m == pytest.approx(0.38)


def test_bench_sections_draw_from_the_seed(monkeypatch):
    seen = {}

    def record(key):
        def section(quick, rng, say):
            seen.setdefault(key, []).append(rng.integers(1 << 62))
            return []

        return section

    monkeypatch.setattr(bench, "SECTIONS", tuple((key, title, record(key)) for key, title, _ in bench.SECTIONS))
    for s in (0, 0, 1):
        bench.run_bench(True, s, say=lambda _: None)
    assert len(seen) == len(bench.SECTIONS)
    for draws in seen.values():
        assert draws[0] == draws[1] != draws[2]  # the same seed repeats, another seed differs
    assert len({draws[0] for draws in seen.values()}) == len(bench.SECTIONS)  # each section its own stream


def test_the_transfer_table_marks_a_drive_that_failed_or_never_moved():
    def row(method, d, reached=True):
        return {"pair": "p", "variant": "reverse", "split": "test", "method": method, "reached_goal": reached,
                "collisions": 0, "hausdorff_to_heldout_m": d, "mean_deviation_m": None if d is None else d / 4,
                "min_clearance_m": 0.2, "demo_min_clearance_m": 0.1, "heldout_right_share": 0.84,
                "train_right_share": None}  # fmt: skip

    rows = [
        row("generic", 0.5),
        row("transfer", 0.25),
        row("cells", 0.4, reached=False),
        row("cells_axis", None, False),
    ]
    table = [line for line in bench.transfer_markdown({"transfer": rows}) if line.startswith("| p |")]
    assert table == [
        "| p | reverse | 0.500 | 0.250 |  |  |  | 0.400 (failed) | did not move (failed) | 0.50 | 0.50 | 0.20 (0.10) "
        "| 0.84 (-) |"
    ]
    still = [row("generic", 0.5), row("transfer", None, False)]  # no ratio for a drive that never moved
    table = [line for line in bench.transfer_markdown({"transfer": still}) if line.startswith("| p |")]
    assert table == ["| p | reverse | 0.500 | did not move (failed) |  |  |  |  |  |  |  | 0.20 (0.10) | 0.84 (-) |"]


def test_bench_tables_say_which_setting_validation_chose_and_whether_it_ships():
    def row(settings, ratio):
        return {"settings": settings, "mean_ratio": ratio, "ratios": [ratio], "all_reached": True, "floor_kept": True}

    kept = {"kind": "features", "rows": [row({"spec": "a"}, 0.604), row({"spec": "b"}, 0.601)],
            "best": {"spec": "b"}, "selected": {"spec": "a"}, "selected_mean_ratio": 0.604, "margin": 0.02,
            "shipped": {"spec": "a"}, "agrees": True}  # fmt: skip
    rejected = {"kind": "cells", "rows": [row({"smooth": 10.0}, 0.511), row({"smooth": 0.01}, 0.372)],
                "best": {"smooth": 0.01}, "selected": {"smooth": 0.01}, "selected_mean_ratio": 0.372,
                "margin": 0.02, "shipped": {"smooth": 10.0}, "agrees": False}  # fmt: skip
    text = "\n".join(bench.transfer_markdown({"transfer_selection": [kept, rejected]}))
    assert "**The feature bases of the features model" in text
    assert (
        "the best, {'spec': 'b'}, has a mean ratio to the generic field of 0.601; the shipped {'spec': 'a'} "
        "(0.604) is within 2% of it and is kept; the shipped defaults are the selected setting." in text
    )
    assert "**The hyperparameters of the cells model" in text
    old = {k: v for k, v in rejected.items() if k not in ("best", "margin", "selected_mean_ratio")}  # older JSON
    assert "\n".join(bench.transfer_markdown({"transfer_selection": [old]})).strip() == text.split("\n\n")[-1].strip()
    assert (
        "the best, {'smooth': 0.01}, has a mean ratio to the generic field of 0.372; the shipped defaults are NOT"
        " the selected setting (the shipped setting 0.511)." in text
    )
    failed = dict(rejected, rows=[dict(rejected["rows"][0], floor_kept=False), rejected["rows"][1]])
    assert "(the shipped setting failed a validation case)." in "\n".join(
        bench.transfer_markdown({"transfer_selection": [failed]})
    )
    tube = dict(kept, rows=[row({"radius_cell": 4.0, "pull": 0.5}, 0.6)], selected={"radius_cell": 4.0, "pull": 0.5})
    assert "**The supervision tube of the features model" in "\n".join(
        bench.transfer_markdown({"transfer_selection": [tube]})
    )
    # A setting passed over at a gate is named, with what it failed.
    own = dict(row({"radius_cell": 3.0, "pull": 1.0}, 0.4), gate_failed="own demonstration",
               gates={"own_demo_m": {"a": 0.1, "b": 3.37}})  # fmt: skip
    noisy = dict(row({"radius_cell": 2.0, "pull": 1.0}, 0.5), gate_failed="rounding",
                 gates={"own_demo_m": {"a": 0.1}, "fit_change": {"gallery": 0.27, "office": 1e-6}})  # fmt: skip
    unsafe = dict(row({"radius_cell": 6.0, "pull": 1.0}, 0.45), gate_failed="random pairs",
                  gates={"random_pairs": {"episodes": 300, "reached": 299, "collisions": 0}})  # fmt: skip
    tube = dict(tube, rows=[*tube["rows"], own, noisy, unsafe], best=tube["selected"])
    text = "\n".join(bench.transfer_markdown({"transfer_selection": [tube]}))
    assert (
        "the best to pass the gates, {'radius_cell': 4.0, 'pull': 0.5}, has a mean ratio to the generic field of 0.600 ("
        in text
    )
    assert (
        "(passed over at the gates: {'radius_cell': 3.0, 'pull': 1.0} (0.400: b 3.370 m from its own demonstration,"
        " past 0.25 m); {'radius_cell': 6.0, 'pull': 1.0} (0.450: 299 of 300 random-pair drives arrived, 0 collided);"
        " {'radius_cell': 2.0, 'pull': 1.0} (0.500: 1e-12 noise moved the gallery fit's weights by 2.7e-01 of the"
        " largest, past 0.001))" in text
    )
    assert all(not bench.admissible(r) for r in (own, noisy, unsafe))
    # A shipped setting that fails a gate says which.
    failing = dict(rejected["rows"][0], gate_failed="rounding", gates={"fit_change": {"gallery": 0.2}})
    gated = dict(rejected, rows=[failing, rejected["rows"][1]])
    assert "(the shipped setting failed a gate: rounding)." in "\n".join(
        bench.transfer_markdown({"transfer_selection": [gated]})
    )
    # No setting met every condition: nothing is chosen, the shipped setting stays, and the cases
    # failed are counted.
    cases = (["w reverse", "k same"], ["w reverse"])
    none = dict(
        kept,
        rows=[dict(row({"spec": n}, r), floor_kept=False, failed_cases=c) for n, r, c in zip("ab", (0.6, 0.5), cases, strict=True)],
        best=None, selected=None, selected_mean_ratio=None, agrees=False,
    )  # fmt: skip
    text = "\n".join(bench.transfer_markdown({"transfer_selection": [none]}))
    assert (
        "**The feature bases of the features model, chosen on validation cases only**: 2 settings tried; none reached"
        " every validation goal without a collision and kept the clearance floor, so nothing is chosen and the"
        " shipped setting, {'spec': 'a'}, stays (the shipped setting failed a validation case: w reverse, k same);"
        " the cases failed, with how many settings failed each: w reverse (2), k same (1)." in text
    )


GOOD_DEMO = "# hfnav demonstration\nt_s,x_m,y_m,yaw_rad\n0,2.5,1.5,0\n1,4.5,1.5,0\n2,6.5,1.5,0\n3,7.5,2.5,0\n"
BACK_DEMO = "# hfnav demonstration\nt_s,x_m,y_m,yaw_rad\n0,7.5,2.5,3.14\n1,7.5,4.5,3.14\n2,4.5,4.5,3.14\n3,2.5,3.5,3.14\n4,2.5,1.5,3.14\n"


def _tiny_pair(tmp_path):
    """The tiny grid driven there and back: two scenarios of one building, with their demos."""
    (tmp_path / "there.csv").write_text(GOOD_DEMO)
    (tmp_path / "back.csv").write_text(BACK_DEMO)
    there = tmp_path / "there.toml"
    there.write_text(GRID.replace('name = "tiny"', 'name = "there"') + '\n[[demos]]\nfile = "there.csv"\n')
    back_grid = GRID.replace('name = "tiny"', 'name = "back"').replace("#...##.G.#", "#...##...#")
    back_grid = back_grid.replace("#........#\n##########", "#.G......#\n##########")
    back = tmp_path / "back.toml"
    back.write_text(back_grid + '\n[[demos]]\nfile = "back.csv"\n')
    return there, back


def test_a_run_that_does_not_learn_still_scores_its_drive_and_says_against_what(tmp_path):
    """--no-learn, a scenario whose only demonstration is held out, and a profile brought from
    elsewhere: each drive is scored against the scenario's demonstration, and the run says which."""
    from hfnav.planner.profile import GridFingerprint, Profile, save_profile
    from hfnav.planner.travel import TravelModel, TravelSpec

    spec = TravelSpec()
    zero = TravelModel(np.zeros(spec.n_even), np.zeros(spec.n_odd), np.zeros(spec.n_even))
    profile = tmp_path / "p.npz"
    save_profile(profile, Profile("features", GridFingerprint((1, 1), 1.0, (0.0, 0.0), ""), zero.to_arrays()))
    demos = SCENARIOS / "demos"
    cases = (
        ("office", ("--no-learn",), "train", demos / "office_keep_right.csv", ["generic"]),
        ("office_return", (), "heldout", demos / "office_return_keep_right.csv", ["generic"]),
        ("office_return", ("--profile", profile), "heldout", demos / "office_return_keep_right.csv",
         ["generic", "transfer"]),
    )  # fmt: skip
    for name, extra, role, demo, fields in cases:
        proc = hfnav("run", SCENARIOS / f"{name}.toml", "--out", tmp_path / "o", *extra, "--force")
        assert proc.returncode == 0, proc.stderr
        report = json.loads((tmp_path / "o" / f"{name}.json").read_text())
        assert [ep["field"] for ep in report["episodes"]] == fields
        assert all(0 < ep["hausdorff_to_demo_m"] < 1.0 for ep in report["episodes"]), report["episodes"]
        assert report["scored_against"] == {"demo": str(demo), "role": role}
        assert f"the largest distance between the drive and {demo}" in proc.stdout
    assert report["profile"] == {"file": str(profile), "kind": "features", "label": "transfer"}
    assert f"profile {profile}: a 'features' profile, driven as 'transfer'" in proc.stdout
    generic, zero_weights = report["episodes"]
    assert zero_weights["hausdorff_to_demo_m"] == pytest.approx(generic["hausdorff_to_demo_m"], abs=0.02)


def test_one_profile_from_demonstrations_in_both_directions(tmp_path):
    there, back = _tiny_pair(tmp_path)
    for model in ("features", "cells"):
        out = tmp_path / f"{model}.npz"
        proc = hfnav("learn", there, back, "--model", model, "--out", out, "--json")
        assert proc.returncode == 0, proc.stderr
        info = json.loads(proc.stdout)
        assert info["scenarios"] == ["there", "back"] and info["model"] == model
        from hfnav.planner.profile import load_profile

        prof = load_profile(out)
        assert prof.kind == model and len(prof.provenance["demonstrations"]) == 2
        alone = [hfnav("learn", sc, "--model", model, "--out", tmp_path / f"{sc.stem}.npz", "--json", "--force")
                 for sc in (there, back)]  # fmt: skip
        counts = [json.loads(proc.stdout)["supervised_cells"] for proc in alone]
        assert info["supervised_cells"] == sum(counts) and min(counts) > 0, (info, counts)


@pytest.mark.slow
def test_learn_reports_each_drive_s_hand_and_warns_when_two_are_opposite(tmp_path):
    """The gallery's wall followed on the right, and its return drive (the same walls, on the left)
    taken as a second training drive: learn says each drive's hand, and warns that one profile
    cannot keep both unless the preference's hand is declared."""
    back = tmp_path / "back.toml"
    back.write_text(
        (SCENARIOS / "gallery_return.toml").read_text()
        .replace('from = "gallery.toml"', f'from = "{SCENARIOS / "gallery.toml"}"')
        .replace('file = "demos/', f'file = "{SCENARIOS / "demos"}/')
        .replace('role = "heldout"', 'role = "train"')
    )  # fmt: skip
    out = tmp_path / "p.npz"
    args = ("learn", SCENARIOS / "gallery.toml", back, "--model", "features", "--max-evaluations", "3", "--out", out)
    proc = hfnav(*args, "--json")
    assert proc.returncode == 0, proc.stderr
    hands = {Path(h["demo"]).name: h["right_share"] for h in json.loads(proc.stdout)["hands"]}
    assert hands["gallery_wall_follow.csv"] >= 0.95 and hands["gallery_return_wall_follow.csv"] <= 0.05
    # The other warning is the 3-evaluation budget's.
    warning = [line for line in proc.stderr.splitlines() if "warning" in line and "before it converged" not in line]
    assert len(warning) == 1 and "gallery_wall_follow.csv" in warning[0] and "--handed no" in warning[0]
    proc = hfnav(*args, "--force", "--handed", "yes")  # declared handed: the drives contradict it
    assert proc.returncode == 0 and "declared handed: check the drive that reads the other way" in proc.stderr
    proc = hfnav(*args, "--force", "--handed", "no")  # declared not handed: either hand is kept
    assert proc.returncode == 0 and "one handed profile" not in proc.stderr, proc.stderr
    assert "nearest obstacle on the right for: " in proc.stdout and "gallery_return_wall_follow.csv 0%" in proc.stdout
    one = hfnav("learn", SCENARIOS / "gallery.toml", "--max-evaluations", "3", "--out", tmp_path / "c.npz")
    assert one.returncode == 0 and "one handed profile" not in one.stderr, one.stderr


def test_the_declared_hand_reaches_the_profile(tmp_path):
    """[learn] handed in the scenarios, --handed over them, and a disagreement refused in one line."""
    from hfnav.planner.profile import load_profile

    there, back = _tiny_pair(tmp_path)
    there.write_text(there.read_text() + "\n[learn]\nhanded = false\n")
    out = tmp_path / "p.npz"
    for model, extra, want in (("features", (), False), ("cells", (), False), ("features", ("--handed", "yes"), True)):
        proc = hfnav("learn", there, back, "--model", model, *extra, "--out", out, "--force", "--max-evaluations",
                     "5", "--json")  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout)["handed"] is want
        prof = load_profile(out)
        assert prof.provenance["handed"] is want
        chiral = prof.data["model_chiral" if model == "cells" else "chiral"]
        assert bool(np.abs(chiral).max() > 0) is want  # declared not handed: no handed part at all
        assert ("place_xy" in prof.data) is (model == "cells" and not want)
    back.write_text(back.read_text() + "\n[learn]\nhanded = true\n")
    out.unlink()
    assert_bad_input(hfnav("learn", there, back, "--model", "features", "--out", out), "there.toml", "back.toml",
                     "handed")  # fmt: skip
    assert not out.exists()
    proc = hfnav("learn", there, back, "--model", "features", "--handed", "no", "--out", out, "--max-evaluations", "3")
    assert proc.returncode == 0, proc.stderr
    assert_bad_input(hfnav("learn", there, "--model", "cells-axis", "--handed", "no", "--out", tmp_path / "a.npz"),
                     "--handed applies to --model cells and features only")  # fmt: skip
    there.write_text(there.read_text().replace("handed = false", "handed = 1"))
    assert_bad_input(hfnav("learn", there, "--out", tmp_path / "b.npz"), "there.toml", "learn.handed", "true or false")


def test_the_learning_budget_binds_every_kind_it_names(tmp_path):
    """--max-evaluations stops the direction-aware fits too (they have their own optimiser
    settings), and the axis-bound baseline, which has no such budget, refuses it."""
    there, _ = _tiny_pair(tmp_path)
    for model in ("features", "cells", "cells-axis"):
        proc = hfnav("learn", there, "--model", model, "--max-evaluations", "2", "--out", tmp_path / "p.npz",
                     "--force", "--json")  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        info = json.loads(proc.stdout)
        assert info["evaluations"] <= 2 and info["stop_reason"] in ("evaluations", "threshold"), (model, info)
        assert info["converged"] == (info["stop_reason"] == "threshold"), info
        cut = "warning: learning stopped at 2 evaluations before it converged"
        assert (cut in proc.stderr) == (info["stop_reason"] == "evaluations"), proc.stderr
    out = tmp_path / "axis.npz"
    proc = hfnav("learn", there, "--model", "features-axis", "--max-seconds", "5", "--out", out)
    assert_bad_input(proc, "--max-evaluations and --max-seconds do not apply")
    assert not out.exists()


def test_a_paper_profile_driven_to_another_goal_is_warned_of(tmp_path):
    """A cells-axis profile holds eq. 2's weights for its own goal: driven to another goal on the
    same grid (the tiny building driven back), run warns; to its own goal, it does not."""
    there, back = _tiny_pair(tmp_path)
    profile = tmp_path / "axis.npz"
    assert hfnav("learn", there, "--model", "cells-axis", "--max-evaluations", "5", "--out", profile).returncode == 0
    warning = "is a 'cells-axis' profile learned for another goal"
    other = hfnav("run", back, "--out", tmp_path / "o", "--profile", profile)
    own = hfnav("run", there, "--out", tmp_path / "o", "--profile", profile)
    assert other.returncode in (0, 1) and own.returncode in (0, 1), (other.stderr, own.stderr)
    assert warning in other.stderr and warning not in own.stderr, (other.stderr, own.stderr)


def test_the_axis_bound_baseline_reports_how_it_stopped_and_logs_its_learning(tmp_path):
    """features-axis said 'lbfgs', 0 supervised cells and a mean angle of 0, and crashed its
    Rerun log on them."""
    there, _ = _tiny_pair(tmp_path)
    proc = hfnav("learn", there, "--model", "features-axis", "--out", tmp_path / "p.npz", "--rrd", tmp_path / "p.rrd",
                 "--json")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["stop_reason"] in (*CONVERGED_REASONS, "evaluations") and info["converged"] == (
        info["stop_reason"] in CONVERGED_REASONS
    )
    assert info["supervised_cells"] > 0 and info["mean_angle_rad"] > 0 and (tmp_path / "p.rrd").stat().st_size > 0


def test_the_scenario_s_optimizer_table_sets_the_paper_learner_only(tmp_path):
    """[learn.optimizer] binds cells-axis; the direction-aware fits keep their own settings and
    run to convergence, and say so: converged exactly when the stop reason is a converged one."""
    there, _ = _tiny_pair(tmp_path)
    there.write_text(there.read_text() + "\n[learn.optimizer]\nmax_evaluations = 2\nthreshold = 0.0\n")
    for model in ("cells-axis", "features", "cells"):
        proc = hfnav("learn", there, "--model", model, "--out", tmp_path / f"{model}.npz", "--json")
        assert proc.returncode == 0, proc.stderr
        info = json.loads(proc.stdout)
        if model == "cells-axis":
            assert info["evaluations"] == 2 and info["stop_reason"] == "evaluations" and not info["converged"], info
        else:
            assert info["evaluations"] > 2 and info["stop_reason"] in CONVERGED_REASONS and info["converged"], info


def test_a_per_cell_profile_refuses_scenarios_of_different_maps(tmp_path):
    there, _ = _tiny_pair(tmp_path)
    other = tmp_path / "other.toml"
    other.write_text(
        GRID.replace('name = "tiny"', 'name = "other"').replace("#...##...#", "#....#...#")
        + '\n[[demos]]\nfile = "there.csv"\n'
    )
    out = tmp_path / "p.npz"
    assert_bad_input(hfnav("learn", there, other, "--model", "cells", "--out", out), "other.toml", "one grid")
    assert not out.exists()
    assert_bad_input(hfnav("learn", there, other, "--model", "cells-axis", "--out", out), "one scenario")
    assert_bad_input(hfnav("learn", there, "--model", "features", "--method", "paper", "--out", out), "cells-axis only")


def test_an_assisted_recording_is_refused_as_a_demonstration_unless_accepted(tmp_path):
    demo = "# hfnav demonstration\n# assist: blend\nt_s,x_m,y_m,yaw_rad\n0,2.5,1.5,0\n1,6.5,1.5,0\n2,7.5,2.5,0\n"
    (tmp_path / "demo.csv").write_text(demo)
    (tmp_path / "tiny.toml").write_text(GRID + '\n[[demos]]\nfile = "demo.csv"\n')
    out = tmp_path / "p.npz"
    proc = hfnav("learn", tmp_path / "tiny.toml", "--out", out)
    assert_bad_input(proc, "demo.csv", "--assist blend", "--accept-assisted")
    assert not out.exists()
    proc = hfnav("learn", tmp_path / "tiny.toml", "--out", out, "--accept-assisted")
    assert proc.returncode == 0, proc.stderr
    assert "warning" in proc.stderr and "--accept-assisted" in proc.stderr and out.exists()
    (tmp_path / "demo.csv").write_text(demo.replace("blend", "off"))  # the user's own driving
    assert hfnav("learn", tmp_path / "tiny.toml", "--out", tmp_path / "q.npz").returncode == 0


@pytest.mark.parametrize(("unassisted_wins", "target"), [((0, 8, 20), "met"), ((0, 9, 20), "n/a"), ((0, 7, 20), "met")])
def test_the_shared_control_target_applies_from_exactly_30_percent_failing(unassisted_wins, target):
    """The table's target column counts whole episodes: 28 of 40 unassisted successes (30% failing)
    is a target row, even where the per-scene rates, rounded to 4 places, average to just over 0.7."""
    from hfnav.tools.bench_assist import markdown

    episodes = (7, 13, 20)
    summary = []
    for k, n in enumerate(episodes):
        for cond, wins in (
            ("unassisted", unassisted_wins[k]),
            ("safety", n),
            ("blend-generic", n),
            ("blend-learned", n),
        ):
            summary.append({"scene": f"s{k}", "user": "delay", "severity": 1.0, "condition": cond, "episodes": n,
                            "success_rate": round(wins / n, 4), "median_time_ratio_to_ideal": 1.1})  # fmt: skip
    rows = [{"scene": "s0", "start": 19, "user": "delay", "condition": "unassisted", "hausdorff_to_demo_m": None}]
    table = [
        line for line in markdown({"assist": {"episodes": rows, "summary": summary}}) if line.startswith("| delay")
    ]
    assert table == [
        f"| delay | 1 | {sum(unassisted_wins) / 40:.0%}, 1.10x | 100%, 1.10x | 100%, 1.10x | 100%, 1.10x | {target} |"
    ]


@pytest.mark.slow
def test_assist_eval_drives_every_condition_and_writes_its_summary(tmp_path):
    out = tmp_path / "e.json"
    proc = hfnav("assist-eval", SCENARIOS / "gallery.toml", "--user", "tremor", "--starts", "2", "--out", out)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    conditions = ("ideal", "unassisted", "safety", "blend-generic", "blend-learned")
    assert tuple(report["summary"]) == conditions
    assert len(report["episodes"]) == 2 * len(conditions)
    by = {(e["start"], e["condition"]): e for e in report["episodes"]}
    assert all(by[(k, "ideal")]["reached"] and by[(k, "ideal")]["collisions"] == 0 for k in range(2))
    # Without a footprint check nothing is refused; with one, never longer than the drive.
    assert all(e["refused_s"] == 0 for e in report["episodes"] if e["condition"] in ("ideal", "unassisted"))
    assert all(0 <= e["refused_s"] <= e["time_s"] for e in report["episodes"])
    # The driver follows the wall as they demonstrated: the learned assist agrees and helps, the
    # generic one (straight across the hall) disagrees and mostly lets them be.
    assert by[(0, "unassisted")]["mean_weight"] == 0.0 and by[(0, "blend-learned")]["mean_weight"] > 0.3
    assert by[(0, "blend-generic")]["mean_weight"] < 0.5 * by[(0, "blend-learned")]["mean_weight"]
    assert (
        by[(0, "unassisted")]["hausdorff_to_demo_m"] is not None
        and by[(1, "unassisted")]["hausdorff_to_demo_m"] is None
    )
    assert report["starts"][0]["xy_m"] == pytest.approx([0.75, 5.0], abs=1e-9)
    assert (report["assist_release_s"], report["assist_tolerance_rad"], report["assist_max_lag_s"]) == (0.4, 0.8, 1.2)
    # Start 0 (the scenario's own) drives the same episodes from the same seed, however many starts follow.
    again = tmp_path / "f.json"
    hfnav("assist-eval", SCENARIOS / "gallery.toml", "--user", "tremor", "--starts", "1", "--out", again)
    assert json.loads(again.read_text())["episodes"] == [e for e in report["episodes"] if e["start"] == 0]


@pytest.mark.parametrize("command", ["teleop", "assist-eval"])
def test_the_blend_options_reach_the_assist_and_its_record(command):
    from hfnav.tools.cli import build_parser
    from hfnav.tools.teleop import assist_record, assist_settings

    base = (
        [command, "s.toml", "--out", "x.csv"]
        if command == "teleop"
        else [command, "s.toml", "--user", "switch", "--out", "x.json"]
    )
    default = build_parser().parse_args(base)
    given = build_parser().parse_args([*base, "--assist-max-lag-s", "0.5", "--assist-release-s", "0.8"])
    assert assist_settings(default, "blend").lag_max_s == 1.2
    s = assist_settings(given, "blend")
    assert s.lag_max_s == 0.5 and s.agreement_time_s == 0.8 and s.mode == "blend"
    assert assist_record(given) == {"assist_release_s": 0.8, "assist_tolerance_rad": 0.8, "assist_max_lag_s": 0.5}
    assert assist_settings(default, "blend").turn_range_radps == math.inf
    switch = build_parser().parse_args([*base, "--assist-turn-range-radps", "0.8"])
    assert assist_settings(switch, "blend").turn_range_radps == 0.8
    assert assist_record(switch)["assist_turn_range_radps"] == 0.8


def test_teleop_says_when_and_how_long_the_footprint_check_stopped_the_chair(tmp_path):
    """Alongside a wall, a turn on the spot would swing a corner into the 4 cm margin: with the
    safety filter the chair stops and the summary says for how long; unfiltered it turns."""
    probe = tmp_path / "probe.toml"
    probe.write_text(ROOM.replace("GOALS", "[9.0, 3.0]"))
    problem = build_problem(load_scenario(probe))
    xy = _against_the_south_wall(build_assistant(problem, AssistSettings(mode="safety")))
    room = tmp_path / "room.toml"  # a thin C-space, so that the start may lie this close
    room.write_text(
        ROOM.replace("GOALS", "[9.0, 3.0]")
        .replace("[1.5, 3.0]", f"[{xy[0]:.3f}, {xy[1]:.3f}]")
        .replace("resolution_m = 0.1", "resolution_m = 0.1\ninflate_m = 0.1")
    )
    script = tmp_path / "turn.script"
    script.write_text("0.0 set 0.0 0.8\n1.5 quit\n")
    held = hfnav("teleop", room, "--out", tmp_path / "held.csv", "--assist", "safety", "--input", f"script:{script}")
    assert held.returncode == 0, held.stderr
    line = next(ln for ln in held.stdout.splitlines() if "footprint check stopped the chair" in ln)
    drive_s = float(held.stdout.split(" ticks, ")[1].split(" s,")[0])
    refused_s = float(line.split(" for ")[1].split(" s ")[0])
    assert drive_s == pytest.approx(1.5, abs=0.05) and drive_s - 0.1 <= refused_s <= drive_s  # held throughout
    assert "0.04 m" in line
    rows, _ = contents(tmp_path / "held.rrd")
    assert rows["/events/teleop/refused"] == 1 and rows["/events/teleop/collision"] == 0  # one spell, no contact
    assert rows["/control/teleop/assist/refused"] == round(drive_s * 30) + 1
    free = hfnav("teleop", room, "--out", tmp_path / "free.csv", "--input", f"script:{script}")
    assert free.returncode == 0 and "stopped the chair" not in free.stdout
