"""`demograsp show-skill SKILL.json --out fig.png`: the paper's Figs. 6-9 for one skill.

Fig. 6: the SOM's nodes before and after training, projected on the ground (x-y) plane (the
SOM is re-trained from the demonstration points stored in the skill with the stored
parameters — training is seeded, so it is the same map). Figs. 7-9: the demonstrations with the
learned trajectory overlaid, in 3D and in the three projections.
"""

from __future__ import annotations

import argparse

from demograsp.errors import DemograspError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "show-skill", help="plot a skill: SOM before/after (Fig. 6), demos + trajectory "
                           "(Figs. 7-9)",
        description="Draw a learned skill: the 3D SOM before and after training projected on "
                    "the ground plane, and the demonstrations with the learned trajectory in "
                    "3D and in the x-y, x-z and y-z projections. The SOM panels need the "
                    "demonstration points stored in the skill (learn without --no-demos).")
    p.add_argument("skill", metavar="SKILL.json")
    p.add_argument("--out", required=True, help="PNG (or PDF/SVG) file to write")
    p.add_argument("--dpi", type=int, default=110)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from demograsp.learning.figures import draw_skill
    from demograsp.learning.skill import GraspSkill

    skill = GraspSkill.load(args.skill)
    if not args.out:
        raise DemograspError("--out is required")
    info = draw_skill(skill, args.out, dpi=args.dpi)
    if not info["som"]:
        print("note: the skill stores no demonstrations; SOM panels left empty")
    print(f"wrote {args.out}")
    return 0
