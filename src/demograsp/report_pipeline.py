"""The pipeline's report: the paper's figures re-made on this run's data, accuracy against the
studio's ground truth, executions on the simulated robot, and the time per stage."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from demograsp.io import read_json
from demograsp.report import Report, figure_png


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def barrett_sketch(ax, spread_rad: float, fingers_rad: Sequence[float], title: str = "") -> None:
    """Top view of a BH8: finger 3 fixed, fingers 1 and 2 turned by the spread angle; each
    finger drawn shorter the more it is closed."""
    ax.add_patch(_plt().Circle((0, 0), 0.045, color="#999", alpha=0.6))
    bases = {1: (0.025, np.pi / 2 - spread_rad / 2 + np.pi / 2), 2: (-0.025,
             -np.pi / 2 + spread_rad / 2 + np.pi / 2), 3: (0.0, -np.pi / 2)}
    for k, (x0, ang) in bases.items():
        close = float(fingers_rad[k - 1]) if len(fingers_rad) >= k else 0.0
        length = 0.12 * np.cos(min(close, 2.4) / 2)
        b = np.array([x0, 0.03 if k < 3 else -0.03])
        tip = b + length * np.array([np.cos(ang), np.sin(ang)])
        ax.plot([b[0], tip[0]], [b[1], tip[1]], lw=6, solid_capstyle="round",
                color=("#3060c0", "#c03030", "#30a040")[k - 1])
    ax.set_aspect("equal")
    ax.set_xlim(-0.16, 0.16)
    ax.set_ylim(-0.16, 0.16)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=8)


def posture_figure(analysis_dirs: Sequence[Path], demo_files: Sequence[Path]) -> bytes | None:
    """Fig. 5: hand image, tracker weights and the chosen Barrett configuration per grasp."""
    from demograsp.demonstrations import read_demonstrations

    rows = []
    for adir, dfile in zip(analysis_dirs, demo_files):
        p = adir / "postures.npz"
        if not p.is_file():
            continue
        z = np.load(p, allow_pickle=False)
        demos = {str(d.index): d for d in read_demonstrations(dfile)}
        for k in range(len(z["names"])):
            idx = str(z["names"][k]).split(":")[0]
            d = demos.get(idx)
            if d is None or not d.barrett:
                continue
            rows.append((z["crops"][k], z["weights"][k], d))
            break                      # one example per recording
    if not rows:
        return None
    plt = _plt()
    fig, axes = plt.subplots(3, len(rows), figsize=(3.0 * len(rows), 8.4), squeeze=False)
    for j, (crop, w, d) in enumerate(rows):
        axes[0, j].imshow(crop[..., ::-1])
        axes[0, j].set_title(f"{d.object}: tracked hand at stop", fontsize=9)
        axes[1, j].imshow(w, cmap="gray")
        axes[1, j].set_title("step-2 weights", fontsize=9)
        b = d.barrett
        barrett_sketch(axes[2, j], float(b["spread_rad"]), b["fingers_rad"],
                       f"{d.grasp_type} ({d.grasp_confidence:.2f}) -> spread "
                       f"{np.degrees(b['spread_rad']):.0f} deg")
        for a in axes[:2, j]:
            a.set_xticks([])
            a.set_yticks([])
    fig.tight_layout()
    return figure_png(fig)


def write_pipeline_report(result, recordings: Sequence[Path], title: str = "demograsp report"
                          ) -> Path:
    """Write `result.out/report.html` (self-contained) and return its path."""
    out = Path(result.out)
    rep = Report(title, f"{len(recordings)} recording(s), {len(result.skills)} skill(s)")
    rec_dirs = sorted((out / "recordings").iterdir()) if (out / "recordings").is_dir() else []
    demo_files = [d / "demos.json" for d in rec_dirs]

    # summary per object
    rep.heading("Skills learned and executed")
    rows = []
    for obj, path in sorted(result.skills.items()):
        sk = read_json(path)
        trials = result.executions.get(obj, [])
        rate = float(np.mean([t["success"] for t in trials])) if trials else float("nan")
        lift = float(np.mean([t["lift_m"] for t in trials])) if trials else float("nan")
        rows.append([obj, sk.get("grasp_type"), sk["stats"].get("demonstrations"),
                     sk["stats"].get("points"), sk["stats"].get("states"),
                     len(sk["trajectory"]), rate, lift])
    rep.table(["object", "grasp type", "demos", "points", "states", "path points",
               "success rate", "lift (m)"], rows)

    if result.evaluation:
        rep.heading("Accuracy against the studio's ground truth")
        rows = []
        for name, ev in result.evaluation.items():
            rows.append([name, ev["track_rmse_m"] * 100, ev["track_max_m"] * 100,
                         f'{ev["demos_found"]}/{ev["demos_truth"]}',
                         f'{ev["demos_matched"]}', ev["interval_err_max_s"],
                         f'{ev["objects_right"]}/{ev["demos_truth"]}',
                         f'{ev["grasps_right"]}/{ev["demos_truth"]}'])
        rep.table(["recording", "3D RMSE (cm)", "3D max (cm)", "demos found",
                   "matched (±0.5 s)", "interval err max (s)", "right object",
                   "right grasp"], rows)

    # Fig. 4: colour vs colour+texture over wood
    rep.heading("Fig. 4 — colour vs colour+texture tracking over wood")
    rep.text("The 2D tracker alone (one view, no stereo checks), started on the hand at the "
             "first demonstration's start, with each feature set; its own loss detection and "
             "re-acquisition are in play. Top rows: colour only (hue x saturation); bottom "
             "rows: colour + LBP texture. Beside each: the colour+texture tracker's step-2 "
             "weight images (Fig. 5, middle column).")
    for rec in recordings[:3]:
        fig4, fig5 = _tracking_figure(rec)
        rep.figures([(fig4, f"{Path(rec).name}: colour (top) vs colour+texture (bottom)"),
                     (fig5, f"{Path(rec).name}: weight images")], widths=[3, 1])

    fig5 = posture_figure(rec_dirs, demo_files)
    if fig5 is not None:
        rep.heading("Fig. 5 — hand postures, tracker weights, Barrett configuration")
        rep.figure(fig5, "The tracker's step-2 weights segment the hand; eigen-hands on them "
                         "give the grasp type, mapped to a BH8 configuration.")

    rep.heading("Figs. 6–9 — SOM and learned trajectories")
    for obj, path in sorted(result.skills.items()):
        png = _skill_figure(path)
        if png is not None:
            rep.figure(png, f"{obj}: SOM before/after (ground plane), demonstrations and the "
                            "learned trajectory.")

    if result.executions:
        rep.heading("Execution on the simulated PA10-6C + Barrett BH8")
        items = [(out / "executions" / f"{o}.png", o) for o in sorted(result.executions)
                 if (out / "executions" / f"{o}.png").is_file()]
        if items:
            rep.figures(items)
        rows = [[o, t["success"], t["lift_m"], t["ik_failures"], t["reason"]]
                for o, ts in sorted(result.executions.items()) for t in ts]
        rep.table(["object", "success", "lift (m)", "IK failures", "verdict"], rows)

    rep.heading("Time per stage")
    rep.table(["stage", "seconds"], [[k, float(v)] for k, v in result.timings.items()])
    if result.warnings:
        rep.heading("Warnings")
        for w in result.warnings:
            rep.text(w, "note")
    return rep.write(out / "report.html")


def _tracking_figure(recording: Path) -> tuple[bytes, bytes]:
    """Figs. 4 and 5 (middle column) of the 2D tracker alone, over a recording's first
    demonstration (from the truth's start when the recording has truth)."""
    from demograsp.recording import Recording
    from demograsp.tracking.figures import make_figures

    rec = Recording.open(recording)
    start, n = 0, 100
    if rec.has_truth:                # the first demonstration: the hand crosses the table
        d = rec.truth().demos
        start = int(round(float(d["start_s"][0]) * rec.fps))
        n = int(round((float(d["stop_s"][0]) - float(d["start_s"][0])) * rec.fps)) + 10
    with tempfile.TemporaryDirectory() as d:
        fig4, fig5 = make_figures(str(recording), d, n_frames=n, n_show=3, start=start)
        return fig4.read_bytes(), fig5.read_bytes()


def _skill_figure(path: Path) -> bytes | None:
    try:
        from demograsp.learning.figures import draw_skill
        from demograsp.learning.skill import GraspSkill
    except ImportError:
        return None
    with tempfile.TemporaryDirectory() as d:
        png = Path(d) / "skill.png"
        draw_skill(GraspSkill.load(path), str(png), dpi=80)
        return png.read_bytes() if png.is_file() else None
