"""The paper's Figs. 6-9 for one skill: the SOM's nodes before and after training projected on
the ground plane (re-trained, seeded, from the demonstrations the skill stores), and the
demonstrations with the learned trajectory in 3D and in the three projections."""

from __future__ import annotations

import numpy as np


def draw_skill(skill, out: str, dpi: int = 110) -> dict:
    """Render the figure to `out`; returns what was drawn (for callers and tests)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from demograsp.io import atomic_path
    from demograsp.learning.gridworld import state_quality
    from demograsp.learning.som import GridSOM3D

    demos = skill.demonstrations or []
    traj = skill.trajectory
    som = None
    if demos:
        lp = skill.learning or {}
        som = GridSOM3D(lp.get("grid", 18), seed=lp.get("seed", 0),
                        **(lp.get("som_params") or {})).fit(np.concatenate(demos))
    fig = plt.figure(figsize=(15, 9.5))
    title = (f"{skill.object} — {skill.grasp_type} grasp, {len(demos)} demonstrations, "
             f"{skill.stats.get('states', '?')} states, "
             f"{skill.stats.get('iterations', '?')} Q iterations")
    fig.suptitle(title)

    def som_panel(ax, nodes, label, color):
        ax.scatter(nodes[:, 0], nodes[:, 1], s=1.5, c=color, cmap="viridis", vmin=0, vmax=1,
                   linewidths=0)
        ax.set_title(label)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")

    if som is not None:
        q = state_quality(som)
        som_panel(fig.add_subplot(2, 3, 1), som.initial_nodes_,
                  "Fig. 6a: initial SOM (ground plane)", np.zeros(len(q)))
        som_panel(fig.add_subplot(2, 3, 2), som.nodes_,
                  "Fig. 6b: trained SOM (colour = state quality)", q)
    else:
        for k in (1, 2):
            ax = fig.add_subplot(2, 3, k)
            ax.text(0.5, 0.5, "no demonstrations stored in the skill", ha="center")
            ax.set_axis_off()

    ax3 = fig.add_subplot(2, 3, 3, projection="3d")
    for d in demos:
        ax3.plot(d[:, 0], d[:, 1], d[:, 2], color="0.6", lw=0.7)
    ax3.plot(traj[:, 0], traj[:, 1], traj[:, 2], color="crimson", lw=2.5, label="learned")
    ax3.scatter(*traj[-1], color="k", s=20, label="grasp point")
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z")
    ax3.set_title("demonstrations (grey) and learned trajectory")
    ax3.legend(loc="upper left", fontsize=8)

    for k, (i, j, name) in enumerate([(0, 1, "x-y (ground plane)"), (0, 2, "x-z"),
                                      (1, 2, "y-z")]):
        ax = fig.add_subplot(2, 3, 4 + k)
        for d in demos:
            ax.plot(d[:, i], d[:, j], color="0.6", lw=0.7)
        ax.plot(traj[:, i], traj[:, j], color="crimson", lw=2.5)
        ax.plot(traj[0, i], traj[0, j], "o", color="crimson", ms=4)
        ax.set_title(f"projection {name}")
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    suffix = "." + out.rsplit(".", 1)[-1] if "." in out else ".png"
    with atomic_path(out, suffix=suffix) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return {"som": som is not None, "demonstrations": len(demos), "points": len(traj)}
