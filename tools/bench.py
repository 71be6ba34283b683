"""``hfnav bench``: every speed and quality claim, measured side by side in one run.

Sections (JSON keys): ``machine``, ``learner`` (the paper's four experiments, both methods),
``learner_scale`` (indoor grids of about 50^2 to 200^2 cells, and one room of an epic floor plan), ``solver`` (synthetic and epic
maps, every solver), ``sim`` (real-time factor with logging, rays per second, controller time
per tick, random-start reach rates), ``transfer`` (every pair, variant and method of
``scenarios/transfer/pairs.toml``), ``profile_safety`` (every shipped profile on random start
and goal pairs), ``transfer_selection``, ``occupancy``, ``static_pieces`` and ``assist`` (shared
control with simulated impaired drivers, every shipped scene). Timings are medians: of 5 runs on maps up
to 20,000 cells, of 3 for direct solves under 15 s, one run otherwise (SOR runs to its budget);
ratios compare methods from this run. Every random choice (synthetic maps, random starts) comes
from ``--seed``: section ``k`` draws from ``numpy.random.default_rng([seed, k])``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hfnav.sim.transfer import FIT_RTOL, NO_REGRESSION_M, admissible
from hfnav.tools import bench_assist as assist
from hfnav.tools import bench_floorplans as floorplans
from hfnav.tools import bench_sections as sections
from hfnav.tools.common import InputError, seed
from hfnav.tools.output import OutputSet, write_json


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "bench", help="measure speed and quality side by side; write JSON and Markdown tables", description=__doc__,
        **kw,
    )  # fmt: skip
    p.add_argument("--quick", action="store_true", help="a smoke run of about four minutes")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.json", help="results; FILE.md gets the tables")
    p.add_argument("--seed", type=seed, default=0, help="seed of the synthetic maps and random starts")
    p.add_argument("--force", action="store_true", help="overwrite existing FILE.json and FILE.md")
    p.add_argument(
        "--figures",
        type=Path,
        metavar="DIR",
        help="also draw the README's transfer and shared-control figures into DIR",
    )


def main(args) -> int:
    shipped = [f for f in sections.SCENARIOS.rglob("*") if f.is_file()]  # what the sections read
    with OutputSet(force=args.force, inputs=shipped) as outputs:
        out, md = outputs.add(args.out), outputs.add(args.out.with_suffix(".md"))
        figure = outputs.add(args.figures / "transfer_keep_right.png") if args.figures else None
        assist_png = outputs.add(args.figures / "assist_apartment.png") if args.figures else None
        result = run_bench(args.quick, args.seed, say=lambda msg: print(msg, flush=True))
        write_json(out, result)
        text = markdown(result)
        md.write_text(text)
        if figure is not None and not sections.transfer_figure(figure):
            raise InputError(
                "--figures: the transfer section drew no keep_right return trip or rotation (with --quick?)"
            )
        if assist_png is not None:
            assist.assist_figure(assist_png, seed=args.seed)
    print(text)
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    return 0


SECTIONS = (
    ("learner", "learner: the paper's experiments", sections.bench_learner),
    ("learner_scale", "learner at scale", sections.bench_learner_scale),
    ("solver", "solver", sections.bench_solver),
    ("sim", "simulation", sections.bench_sim),
    ("transfer", "transfer: return trips, rotated rooms, new places", sections.bench_transfer),
    ("profile_safety", "learned profiles on random start and goal pairs", sections.bench_profile_safety),
    (
        "transfer_selection",
        "transfer hyperparameters, chosen on the validation cases",
        sections.bench_transfer_selection,
    ),
    ("occupancy", "occupancy: obstacles lost at coarser resolutions", floorplans.bench_occupancy),
    ("static_pieces", "physics and rays against the number of static pieces", floorplans.bench_static_pieces),
    ("assist", "shared control: simulated impaired drivers on the shipped scenes", assist.bench_assist),
)


def run_bench(quick: bool, seed: int = 0, say=print) -> dict:
    """Every section, in order; section ``k`` draws its random choices from ``default_rng([seed, k])``."""
    result = {"quick": quick, "seed": seed, "machine": sections.machine()}
    for k, (key, title, section) in enumerate(SECTIONS):
        say(title)
        result[key] = section(quick, np.random.default_rng([seed, k]), say)
    return result


def markdown(result: dict) -> str:
    """The README's benchmark tables, generated from a bench JSON."""
    m = result["machine"]
    lines = [
        f"Measured on {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, {m['date']}"
        + (" (`--quick`)" if result.get("quick") else "")
        + ".",
        "",
    ]
    lines += [
        "**Learning, the paper's experiments** (node supervision, threshold 1e-8; the paper needed 104,136 to 268,224 iterations)",
        "",
    ]
    lines += [
        "| experiment | method | evaluations | seconds | final error | reached | adjoint evals to the paper's error |",
        "|---|---|---:|---:|---:|:---:|---:|",
    ]
    for r in result["learner"]:
        if r["supervision"] != "nodes":
            continue
        extra = r.get("adjoint_evaluations_to_paper_error")
        lines.append(
            f"| {r['experiment']} | {r['method']} | {r['evaluations']} | {r['seconds']:.3f} | {r['final_error']:.2e} | {'yes' if r['reached_threshold'] else 'no'} | {'' if extra is None else extra} |"
        )
    lines += [
        "",
        "**Tube supervision** (default): the path followed from the demonstration's start",
        "",
        "| experiment | evaluations | seconds | reaches goal | Hausdorff to demo (cells) |",
        "|---|---:|---:|:---:|---:|",
    ]
    for r in result["learner"]:
        if r["supervision"] == "tube":
            lines.append(
                f"| {r['experiment']} | {r['evaluations']} | {r['seconds']:.3f} | {'yes' if r['reaches_goal'] else 'no'} | {r['hausdorff_cells']:.3f} |"
            )
    lines += [
        "",
        "**Learning at scale** (tube supervision, threshold 1e-6 or a stall; the apartment on the whole map, the epic floor plan in one room by region learning; ratios to solves of the same map timed in the same run)",
        "",
        "| scene | grid | cells | learned cells | evaluations | seconds | stop | x one solve | x naive splu | peak RSS GB |",
        "|---|---|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for r in result["learner_scale"]:
        room = r.get("region") == "demos"
        ratios = (
            f"{r['ratio_to_one_solve']:.2f} | {r['ratio_to_naive_splu']:.2f} | {r['peak_rss_gb']:.2f}"
            if room
            else " |  | "
        )
        lines.append(
            f"| {r['scene']} | {r['rows']}x{r['cols']} | {r['cells']} | {r['region_cells'] if room else 'all'} | "
            f"{r['evaluations']} | {r['seconds']:.2f} | {r.get('stop_reason', '')} | {ratios} |"
        )
    lines += [
        "",
        "**Solvers** (t = 0; `valid` = share of goal-connected cells whose extracted path reaches a goal; "
        "naive splu = scipy's `splu` with default options and one solve of the same generic system, timed in the same run: "
        "no peeling, so on the mazes its field underflows where `direct` peels; `direct` orders by SuperLU's minimum degree, "
        "`ND` by `planner/ordering.py`)",
        "",
        "| map | cells | naive splu s | direct s | direct / naive | direct, ND order s | ND / naive | direct valid | direct-phi valid | sor s | sor valid | sor converged |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    by_map: dict = {}
    for r in result["solver"]:
        by_map.setdefault(r["map"], {})[r["method"]] = r
    for name, d in by_map.items():
        dr, mm, ph, so, nv = d.get("direct"), d.get("direct-nd"), d.get("direct-phi"), d.get("sor"), d.get("splu-naive")
        lines.append(
            f"| {name} | {dr['cells']} | {nv['seconds']:.4f} | {dr['seconds']:.4f} | {dr['ratio_to_naive_splu']:.2f} | "
            f"{mm['seconds']:.4f} | {mm['ratio_to_naive_splu']:.2f} | {dr['valid_fraction']:.4f} | {ph['valid_fraction']:.4f} | "
            f"{so['seconds']:.3f} | {so['valid_fraction']:.4f} | {'yes' if so['converged'] else 'no'} |"
        )
    s = result["sim"]
    lines += ["", "**Simulation**", "", "| measure | value |", "|---|---:|"]
    lines += [
        f"| real-time factor, headless episode with logging | {s['realtime_factor']:.1f}x |",
        f"| rays per second (rayTestBatch) | {s['rays_per_second']:.0f} |",
        f"| seconds per 10,000 rays | {s['seconds_per_10k_rays']:.4f} |",
        f"| seconds per 10,000 cells, conservative grid | {s['seconds_per_10k_cells_conservative']:.4f} |",
        f"| physics steps per second (one chair) | {s['physics_steps_per_second']:.0f} |",
        f"| controller ms per tick (median / p95) | {s['controller_ms_per_tick_median']:.3f} / {s['controller_ms_per_tick_p95']:.3f} |",
        f"| one episode's .rrd | {s['episode_rrd_bytes'] / 1e6:.2f} MB for {s['episode_sim_seconds']:.0f} s |",
    ]
    lines += [
        "",
        "| scene | random starts | reached | collisions | median real-time factor |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in s["random_starts"]:
        lines.append(
            f"| {r['scene']} | {r['starts']} | {r['reached']} | {r['collisions']} | {r['median_realtime_factor']:.1f}x |"
        )
    lines += transfer_markdown(result)
    lines += floorplans.markdown(result)
    lines += assist.markdown(result)
    return "\n".join(lines) + "\n"


def _cell(rows: list[dict], method: str) -> str:
    r = next((r for r in rows if r["method"] == method), None)
    if r is None:
        return ""
    mark = "" if r["reached_goal"] and r["collisions"] == 0 else " (failed)"
    d = r["hausdorff_to_heldout_m"]
    return ("did not move" if d is None else f"{d:.3f}") + mark  # None: a path that ends at its start


def _gated(sel: dict) -> str:
    """The settings a sweep passed over at a gate (:func:`hfnav.sim.transfer.passes_gates`), and why."""
    said = []
    for r in sorted((r for r in sel["rows"] if r.get("gate_failed")), key=lambda r: r["mean_ratio"]):
        g, why = r["gates"], r["gate_failed"]
        if why == "own demonstration":
            name, far = max(g["own_demo_m"].items(), key=lambda kv: kv[1])
            because = f"{name} {far:.3f} m from its own demonstration, past {NO_REGRESSION_M:g} m"
        elif why == "rounding":
            name, moved = max(g["fit_change"].items(), key=lambda kv: kv[1])
            because = f"1e-12 noise moved the {name} fit's weights by {moved:.1e} of the largest, past {FIT_RTOL:g}"
        else:
            d = g["random_pairs"]
            because = f"{d['reached']} of {d['episodes']} random-pair drives arrived, {d['collisions']} collided"
        said.append(f"{r['settings']} ({r['mean_ratio']:.3f}: {because})")
    return f" (passed over at the gates: {'; '.join(said)})" if said else ""


def _passing(sel: dict) -> str:
    return " to pass the gates" if any(r.get("gate_failed") for r in sel["rows"]) else ""


def _none_chosen(sel: dict) -> str:
    """A selection in which no setting met every condition: how many failed which case, and the
    gates, and that the shipped setting stays."""
    rows = sel["rows"]
    failed: dict[str, int] = {}
    for r in rows:
        for case in r.get("failed_cases", []):
            failed[case] = failed.get(case, 0) + 1
    cases = ", ".join(f"{case} ({n})" for case, n in sorted(failed.items(), key=lambda kv: -kv[1]))
    gated = sum(1 for r in rows if r.get("gate_failed"))
    return (
        f"{len(rows)} settings tried; none reached every validation goal without a collision"
        f"{',' if gated else ' and'} kept the clearance floor{' and passed the gates' if gated else ''}, so nothing"
        " is chosen and the shipped "
        f"setting, {sel['shipped']}, stays ({_shipped_score(sel)})"
        + (f"; the cases failed, with how many settings failed each: {cases}" if cases else "")
        + (f"; {gated} admissible setting{'s' if gated > 1 else ''} failed a gate{_gated(sel)}" if gated else "")
        + "."
    )


def _shipped_score(sel: dict) -> str:
    """How the shipped setting of a selection scored: its mean ratio, or why it was not admissible."""
    row = next((r for r in sel["rows"] if r["settings"] == sel.get("shipped")), None)
    if row is None:
        return "the shipped setting is not in the grid"
    if row.get("gate_failed"):
        return f"the shipped setting failed a gate: {row['gate_failed']}"
    if not admissible(row):
        failed = ", ".join(row.get("failed_cases", []))
        return "the shipped setting failed a validation case" + (f": {failed}" if failed else "")
    return f"the shipped setting {row['mean_ratio']:.3f}"


def _hands(row: dict) -> str:
    """A case's held-out and training drives' hands as a table cell, blank where a drive has none."""

    def share(key):
        v = row.get(key)
        return "-" if v is None else f"{v:.2f}"

    return "" if "heldout_right_share" not in row else f"{share('heldout_right_share')} ({share('train_right_share')})"


def transfer_markdown(result: dict) -> list[str]:
    """Tables of the transfer cases (test split only), the validation cases and the safety runs."""
    lines = []
    rows = result.get("transfer") or []
    methods = ("generic", "transfer", "transfer_2demos", "transfer_axis", "maxent_irl", "cells", "cells_axis")
    for split, title in (
        ("test", "Transfer, test cases"),
        ("validation", "Transfer, validation cases (the hyperparameter sweeps score these)"),
    ):
        cases: dict = {}
        for r in rows:
            if r["split"] == split:
                cases.setdefault((r["pair"], r["variant"]), []).append(r)
        if not cases:
            continue
        lines += [
            "",
            f"**{title}** (Hausdorff distance in metres of the driven path to the held-out demonstration; "
            "the mean deviation, the mean distance from the driven path to the demonstration, as the ratio of "
            "the new model's to the generic field's; a drive's hand, the share of its way within 1.5 m of an obstacle "
            "along which the nearest one is on its right: 1 always, 0 never)",
            "",
        ]
        lines += [
            "| pair | variant | " + " | ".join(methods)
            + " | transfer / generic | mean deviation transfer / generic | transfer clearance (demo) m"
            + " | hand of the held-out drive (training drive) |"
        ]  # fmt: skip
        lines += ["|---|---|" + "---:|" * (len(methods) + 4)]
        for (pair, variant), rs in cases.items():
            g = next(r for r in rs if r["method"] == "generic")
            t = next((r for r in rs if r["method"] == "transfer"), None)
            dt, dg = (None, None) if t is None else (t["hausdorff_to_heldout_m"], g["hausdorff_to_heldout_m"])
            ratio = "" if dt is None or not dg else f"{dt / dg:.2f}"
            mt, mg = (None, None) if t is None else (t.get("mean_deviation_m"), g.get("mean_deviation_m"))
            mean_ratio = "" if mt is None or not mg else f"{mt / mg:.2f}"
            clear = "" if t is None else f"{t['min_clearance_m']:.2f} ({t['demo_min_clearance_m']:.2f})"
            lines.append(
                f"| {pair} | {variant} | "
                + " | ".join(_cell(rs, m) for m in methods)
                + f" | {ratio} | {mean_ratio} | {clear} | {_hands(g)} |"
            )
    for sel in result.get("transfer_selection") or []:
        named = (("spec", "feature bases"), ("pull", "supervision tube"))
        what = next((name for key, name in named if key in sel["rows"][0]["settings"]), "hyperparameters")
        if sel["selected"] is None:
            lines += ["", f"**The {what} of the {sel['kind']} model, chosen on validation cases only**: "
                      + _none_chosen(sel)]  # fmt: skip
            continue
        ok = [r for r in sel["rows"] if admissible(r)]
        best = min(ok, key=lambda r: r["mean_ratio"]) if ok else min(sel["rows"], key=lambda r: r["mean_ratio"])
        kept = sel.get("best", sel["selected"]) != sel["selected"]
        lines += ["", f"**The {what} of the {sel['kind']} model, chosen on validation cases only**: "
                  f"{len(sel['rows'])} settings tried; the best{_passing(sel)}, {best['settings']}, has a mean ratio to the generic "
                  f"field of {best['mean_ratio']:.3f}"
                  + _gated(sel)
                  + (f"; the shipped {sel['selected']} ({sel['selected_mean_ratio']:.3f}) is within "
                     f"{sel['margin']:.0%} of it and is kept" if kept else "")
                  + f"; the shipped defaults {'are' if sel['agrees'] else 'are NOT'} the selected setting"
                  + ("." if sel["agrees"] else f" ({_shipped_score(sel)}).")]  # fmt: skip
    safety = result.get("profile_safety") or []
    if safety:
        lines += ["", "**Learned profiles on random start and goal pairs** (per scene and profile)", ""]
        lines += ["| scene | profile | episodes | reached | collisions | min clearance m | below the 0.10 m floor |"]
        lines += ["|---|---|---:|---:|---:|---:|---:|"]
        for r in safety:
            lines.append(
                f"| {r['scene']} | {r['profile']} | {r['episodes']} | {r['reached']} | {r['collisions']} | "
                f"{r['min_clearance_m']:.3f} | {r['clearance_violations']} |"
            )
    return lines
