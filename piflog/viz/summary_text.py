"""summary.json and compare.json in words: Markdown pages and tables for the Rerun views, and
the lines the commands print.

The simulator and the robot per real set (summary.json ``real.sets``) are one Markdown table
(:func:`sim_vs_robot_markdown`, at ``/real/sim_vs_robot``): counts, both intervals and a
``disagree`` mark per set, where a reader reads numbers rather than colours.
"""

from __future__ import annotations

from typing import Any

from piflog.analysis.agreement import correlation_text


def _interval(lo: float | None, hi: float | None) -> str:
    return "-" if lo is None or hi is None else f"{lo:.2f}-{hi:.2f}"


def sim_vs_robot_markdown(summary: dict[str, Any], level: int = 1) -> str:
    """summary.json's ``real.sets`` as a Markdown table with what the simulator's side is, and
    the sets where the two differ (``level``: of its heading)."""
    real = summary["real"]
    lines = [
        f"{'#' * level} Simulator and robot per set",
        "",
        f"Intervals: {real['confidence'] * 100:g} % Clopper-Pearson. "
        f"Simulator: {real['sim_interval']}.",
        "",
        "| x [mm] | phi [deg] | blind | robot | robot CI | mean d | sim | sim CI | |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in real["sets"]:
        sim = "-" if s["sim_success"] is None else f"{s['sim_success']:.2f}"
        mean_d = "-" if s.get("mean_d") is None else f"{s['mean_d']:.1f}"
        lines.append(
            f"| {s['x_mm']:g} | {s['phi_deg']:g} | {'yes' if s['blind'] else 'no'} | "
            f"{s['successes']}/{s['trials']} | {_interval(s['lower_bound'], s['upper_bound'])} "
            f"| {mean_d} | {sim} | {_interval(s['sim_lower'], s['sim_upper'])} | "
            f"{'**disagree**' if s['disagree'] else ''} |"
        )
    differ = [s for s in real["sets"] if s["disagree"]]
    if differ:
        lines += ["", disagreement_text(differ)]
    return "\n".join(lines) + "\n"


def sets_markdown(sets: list[dict[str, Any]], level: int = 1) -> str:
    """summary.json's ``sets`` (a design without maps: each tested simulated set's own
    counts) as a Markdown table."""
    from piflog.analysis.maps import counts_text

    lines = [
        f"{'#' * level} Simulated trials per set",
        "",
        "No maps: the tested sets span none (summary.json design); each set's own counts.",
        "",
        "| x [mm] | phi [deg] | successes | mean force [N] |",
        "|---|---|---|---|",
    ]
    for c in sets:
        force = "-" if c["mean_force_n"] is None else f"{c['mean_force_n']:.0f}"
        lines.append(f"| {c['x_mm']:g} | {c['phi_deg']:g} | {counts_text(c)} | {force} |")
    return "\n".join(lines) + "\n"


def sessions_markdown(summary: dict[str, Any]) -> list[str]:
    """summary.json's ``sessions`` as Markdown lines (kind, scene digest, trials, seed)."""
    lines = ["| session | kind | scene | trials | seed |", "|---|---|---|---|---|"]
    for s in summary.get("sessions") or []:
        seed = "-" if s["seed"] is None else str(s["seed"])
        lines.append(
            f"| {s['session_id'][:12]} | {s['kind']} | {s['scene_digest'] or '-'} | "
            f"{s['trials']} | {seed} |"
        )
    return lines


def disagreement_text(differ: list[dict[str, Any]]) -> str:
    """One line naming the sets (summary.json ``real.sets`` entries) whose intervals do not
    overlap."""
    where = ", ".join(
        f"[{s['x_mm']:g} mm, {s['phi_deg']:g} deg{', blind' if s['blind'] else ''}]" for s in differ
    )
    return (
        f"the simulator and the robot differ at {len(differ)} set"
        f"{'' if len(differ) == 1 else 's'} ({where}): their 95 % intervals do not overlap"
    )


def summary_markdown(summary: dict[str, Any]) -> str:
    """The summary as a short Markdown page."""
    lines = ["# piflog analysis", ""]
    lines += _counts_lines(summary)
    lines += _best_lines(summary)
    lines += _peaks_lines(summary)
    lines += _bandwidth_lines(summary["kde"])
    agreement = summary["agreement"]
    if agreement:
        lines += ["", "## Sim vs real (Spearman, product map vs mean d)", ""]
        for split, entry in agreement.items():
            if entry is None:
                continue
            lines.append(f"- {split}: {correlation_text(entry)}")
    if summary.get("real"):
        lines += ["", sim_vs_robot_markdown(summary, level=2)]
    learn = summary.get("learn")
    if learn:
        lines += ["", "## learn's certificate beside this analysis", ""]
        lines += [f"- {line}" for line in learn_lines(learn, summary["best"])]
        lines.append(f"- why they may differ: {learn['note']}")
    forces = summary.get("forces")
    if forces:
        lines += _forces_lines(forces)
    disp = summary["displacement"]
    if disp:
        lines += ["", "## Crate displacement (marker M3)", ""]
        lines.append(f"- {disp['trials']} trials; sources: {disp['sources']}")
        lines.append(f"- noise floor: {disp['noise_floor']}")
        lines.append(f"- {disp['tracking_note']}")
    for title, key in (("Fallbacks", "fallbacks"), ("Warnings", "warnings")):
        if summary[key]:
            lines += ["", f"## {title}", ""] + [f"- {w}" for w in summary[key]]
    return "\n".join(lines) + "\n"


def _counts_lines(summary: dict[str, Any]) -> list[str]:
    """The trials and cells counted, the sessions, the notes."""
    c = summary["counts"]
    lines = [
        f"{c['trials']} trials ({c['sim_trials']} simulated, {c['real_trials']} real, "
        f"{c['real_labelled']} labelled) from {c['files']} file(s); "
        f"{c['cells']} cells, {c['cells_over_force_limit']} over the "
        f"{summary['force_limit_n']:g} N limit."
    ]
    lines += ["", *sessions_markdown(summary)]
    for note in summary.get("notes") or []:
        lines += ["", f"*{note}*"]
    lines.append("")
    return lines


def _best_lines(summary: dict[str, Any]) -> list[str]:
    """The best set and its nearest cell (a design without maps: each set's counts), and
    what the maps are."""
    from piflog.analysis.maps import counts_text

    lines: list[str] = []
    best = summary["best"]
    if summary.get("sets"):
        lines += [sets_markdown(summary["sets"], level=2)]
    elif best:
        lines.append(
            f"**Best set** (max of the product map): x = {best['x_mm']:.2f} mm, "
            f"phi = {best['phi_deg']:.2f} deg, value {best['value']:.3f}"
            + (" — on the edge of the tested range" if best["on_boundary"] else "")
        )
        lines.append("")
        lines.append(
            f"Nearest cell [{best['cell']['x_mm']:g}, {best['cell']['phi_deg']:g}]: "
            f"{counts_text(best['cell'])}"
        )
    else:
        lines.append("**Best set**: none (no simulated trial with a success)")
    if summary["method"]["success"] is not None:
        lines += ["", f"Maps: {summary['method']['description']}."]
    return lines


def _peaks_lines(summary: dict[str, Any]) -> list[str]:
    """The peaks' table (with maps only)."""
    from piflog.analysis.maps import counts_text

    if not (summary["peaks"] and summary["method"]["success"] is not None):
        return []
    lines = ["", "| rank | x [mm] | phi [deg] | value | cell | successes | mean force [N] |"]
    lines.append("|---|---|---|---|---|---|---|")
    for p in summary["peaks"]:
        cell = p["cell"]
        force = "-" if cell["mean_force_n"] is None else f"{cell['mean_force_n']:.0f}"
        lines.append(
            f"| {p['rank']} | {p['x_mm']:.2f} | {p['phi_deg']:.2f} | {p['value']:.3f} | "
            f"[{cell['x_mm']:g}, {cell['phi_deg']:g}] | {counts_text(cell)} | {force} |"
        )
    return lines


def _bandwidth_lines(kde: dict[str, Any]) -> list[str]:
    """Each KDE's bandwidth (kernel std), its rule and sample size."""
    lines = ["", "## Bandwidths (kernel std)", ""]
    for name, k in kde.items():
        if k is None:
            lines.append(f"- {name}: none")
        else:
            bw = k["bandwidth"]
            lines.append(
                f"- {name}: {bw['x_mm']:.3g} mm x {bw['phi_deg']:.3g} deg ({k['rule']}, "
                f"N = {k['sample_size']:g})"
            )
    return lines


def _forces_lines(forces: dict[str, Any]) -> list[str]:
    """The measured forces per set and their rank correlations."""
    lines = ["", "## Measured forces (real trials with a wrench)", ""]
    lines += ["| x [mm] | phi [deg] | trials | mean [N] | max [N] | sim [N] |"]
    lines.append("|---|---|---|---|---|---|")
    for s in forces["sets"]:
        sim = "-" if s["sim_n"] is None else f"{s['sim_n']:.1f}"
        lines.append(
            f"| {s['x_mm']:g}{' (blind)' if s['blind'] else ''} | {s['phi_deg']:g} | "
            f"{s['trials']} | {s['mean_n']:.1f} | {s['max_n']:.1f} | {sim} |"
        )
    for title, entry, unit in (
        ("measured vs simulated per set", (forces["agreement"] or {}).get("all"), "sets"),
        (
            "M3 displacement vs measured force",
            (forces["displacement_vs_force"] or {}).get("translation"),
            "trials",
        ),
    ):
        if entry is not None:
            lines.append(f"- {title}: Spearman {correlation_text(entry, unit)}")
    return lines


def learn_lines(learn: dict[str, Any], best: dict[str, Any] | None) -> list[str]:
    """summary.json's ``learn`` in a few lines: learn's certificate, this analysis at learn's
    set, this analysis's own best set (``best``: summary.json's)."""
    from piflog.analysis.maps import counts_text

    chosen = learn["best"]
    if chosen is None:
        return ["learn: no set chosen"]
    where = f"[{chosen['x_mm']:g} mm, {chosen['phi_deg']:g} deg]"
    level = "" if learn["confidence"] is None else f"{learn['confidence'] * 100:g} % "
    interval = _interval(chosen.get("lower_bound"), chosen.get("upper_bound"))
    bound = learn["bound"] or "anytime-valid bound"
    counts = f"{chosen['successes']}/{chosen['trials']}"
    selection = chosen.get("selection")
    if selection:  # later learn versions: chosen on exploring trials, certified on fresh ones
        certificate = (
            f"learn's set {where}: chosen on {selection['successes']}/{selection['trials']}; "
            f"certified {level}{interval} from {counts} fresh trials ({bound})"
        )
    else:
        certificate = f"learn's set {where}: {counts}, certified {level}{interval} ({bound})"
    lines = [certificate]
    at = learn["at_learn_best"]
    if at is not None:
        cell = "no tested cell" if at["cell"] is None else counts_text(at["cell"])
        value = "-" if at["success_map"] is None else f"{at['success_map']:.2f}"
        lines.append(f"this analysis at {where}: cell {cell}; success map {value}")
    if best is not None:
        cell = best["cell"]
        lines.append(
            f"this analysis's best set [{best['x_mm']:.2f} mm, {best['phi_deg']:.2f} deg]: "
            f"nearest cell [{cell['x_mm']:g}, {cell['phi_deg']:g}] {counts_text(cell)}"
            + (" (learn's set)" if learn["same_cell"] else "")
        )
    return lines


def _side(row: dict[str, Any], side: str) -> tuple[str, str]:
    n = row[f"{side}_trials"]
    if n is None:
        return "-", "-"
    return f"{row[f'{side}_successes']}/{n}", _interval(row[f"{side}_lower"], row[f"{side}_upper"])


def compare_sets_markdown(summary: dict[str, Any], level: int = 1) -> str:
    """compare.json's ``sets`` as a Markdown table: both runs' counts and intervals, the
    difference, disjoint intervals and Fisher's p."""
    a, b = summary["a"]["name"], summary["b"]["name"]
    lines = [
        f"{'#' * level} Per set: {a} (A) and {b} (B)",
        "",
        f"Intervals: {summary['intervals']['confidence'] * 100:g} % Clopper-Pearson. "
        f"p: {summary['test']['description']}.",
        "",
        "| x [mm] | phi [deg] | A | A CI | B | B CI | B - A | p | |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in summary["sets"]:
        (ca, ia), (cb, ib) = _side(row, "a"), _side(row, "b")
        diff = "-" if row["difference"] is None else f"{row['difference']:+.2f}"
        p = "-" if row["p_value"] is None else f"{row['p_value']:.2g}"
        lines.append(
            f"| {row['x_mm']:g} | {row['phi_deg']:g} | {ca} | {ia} | {cb} | {ib} | {diff} | {p} "
            f"| {'**disjoint**' if row['disjoint'] else ''} |"
        )
    return "\n".join(lines) + "\n"


def agreement_text(summary: dict[str, Any]) -> str:
    """compare.json's ``agreement`` in one line."""
    g = summary["agreement"]
    n = g["sets_compared"]
    if not n:
        return "no set was tested by both runs"
    return (
        f"{n} set{'' if n == 1 else 's'} tested by both: {g['disjoint']} with disjoint 95 % "
        f"intervals, {g['p_below_alpha']} with Fisher's p < {g['alpha']:g} (about "
        f"{g['expected_by_chance']:.1f} by chance alone at that level; not adjusted for many "
        f"sets)"
    )


def compare_markdown(summary: dict[str, Any]) -> str:
    """The comparison as a short Markdown page: the runs, their scenes, the agreement per set,
    the maps' differences."""
    lines = ["# piflog comparison", ""]
    for side in ("a", "b"):
        run = summary[side]
        lines.append(
            f"- **{side.upper()}: {run['name']}** ({run['kind']}, {run['trials']} trials, "
            f"{len(run['sessions'])} session(s))"
        )
    scenes = summary["scenes"]
    lines += ["", scenes_text(scenes), "", agreement_text(summary), ""]
    for name, d in summary["maps"]["difference"].items():
        if d["mean"] is not None:
            big = d["largest"]
            lines.append(
                f"- {name} B - A: mean {d['mean']:+.3f}, from {d['min']:+.3f} to {d['max']:+.3f}"
                f" (largest at [{big['x_mm']:.1f} mm, {big['phi_deg']:.1f} deg])"
            )
    if summary["maps"]["difference"]:
        lines += ["", f"Maps: {summary['maps']['note']}."]
    for title, key in (("Notes", "notes"), ("Warnings", "warnings")):
        if summary[key]:
            lines += ["", f"## {title}", ""] + [f"- {w}" for w in summary[key]]
    return "\n".join(lines) + "\n"


def scenes_text(scenes: dict[str, Any]) -> str:
    """compare.json's ``scenes`` in one line."""
    if scenes["same"] is None:
        return "scenes: not compared (a run is real trials, or recorded no simulator scene)"
    if scenes["same"]:
        return f"scenes: the same ({', '.join(d or 'not recorded' for d in scenes['a'])})"
    diffs = scenes["differences"]
    shown = "; ".join(diffs[:4]) + (f"; {len(diffs) - 4} more" if len(diffs) > 4 else "")
    return (
        f"scenes differ ({', '.join(d or 'not recorded' for d in scenes['a'])} vs "
        f"{', '.join(d or 'not recorded' for d in scenes['b'])}): {shown or 'one records none'}"
    )
