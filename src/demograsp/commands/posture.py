"""`demograsp posture train|eval|barrett`: eigen-hands posture models (demograsp.posture)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "posture", help="train / evaluate the eigen-hands grasp-type classifier",
        description="View-based PCA on the tracker's weight images (or raw pixels) of the "
                    "frames just before each 'stop' of studio recordings, and a classifier "
                    "in the eigenspace; the grasp type maps to a Barrett configuration.")
    sub = p.add_subparsers(dest="posture_command", metavar="ACTION")
    t = sub.add_parser("train", help="train a model on studio recordings")
    t.add_argument("recordings", metavar="RECORDING", nargs="+")
    t.add_argument("--out", required=True, help="model file (.npz)")
    t.add_argument("--input", choices=("weights", "pixels", "weights+pixels"),
                   default="weights+pixels",
                   help="the tracker's weight image, the grey pixels, or both images of the "
                        "normalised hand region (default, as the bundled model)")
    t.add_argument("--features", choices=("patch", "hog"), default="hog",
                   help="PCA of the standardised patch (eigen-hands) or of its histogram of "
                        "oriented gradients (default, as the bundled model)")
    t.add_argument("--hog-cell", type=int, default=8, help="HOG cell size in patch pixels")
    t.add_argument("--components", type=int, default=40,
                   help="PCA components (default 40, as the bundled model)")
    t.add_argument("--whiten", dest="whiten", action="store_true", default=True,
                   help="scale each PCA component to unit variance (the default, as the "
                        "bundled model)")
    t.add_argument("--no-whiten", dest="whiten", action="store_false",
                   help="keep the PCA coordinates' variances (the best weights-only recipe: "
                        "--input weights --components 20 --no-whiten, see "
                        "docs/formats/demonstrations.md)")
    t.add_argument("--scale", type=float, default=1.5,
                   help="major-axis sigmas of the hand ellipse that fill half the patch")
    t.add_argument("--ellipse", choices=("truth", "track"), default="track",
                   help="hand regions from tracking the recording with the real tracker "
                        "(default: the same weight images the pipeline classifies) or from "
                        "the studio's truth (the tracker's weights for the true hand ellipse)")
    t.add_argument("--classifier", choices=("knn", "lda", "logistic"), default="knn")
    t.add_argument("--size", default="32x32", help="patch size WxH (default 32x32)")
    t.add_argument("--rotate", dest="rotate", action="store_true", default=False,
                   help="rotate the patch to the ellipse's major axis (default: keep the "
                        "image orientation, as the bundled model)")
    t.add_argument("--no-rotate", dest="rotate", action="store_false",
                   help="keep the image orientation (the default)")
    t.add_argument("--augment", type=int, default=0,
                   help="jittered copies of each training patch (tolerance to tracker "
                        "offsets; default 0)")
    t.add_argument("--neighbors", type=int, default=15, help="k of the knn classifier")
    t.add_argument("--grow", type=float, default=1.0,
                   help="weights with re-seeding: grow the tracked ellipse by this factor "
                        "before re-seeding (covers the whole hand; default 1)")
    t.add_argument("--norm", choices=("ellipse", "moments"), default="ellipse",
                   help="normalise the patch with the tracked ellipse (default) or with the "
                        "weight image's own moments")
    t.add_argument("--window", type=float, default=None,
                   help="seconds before each true 'stop' whose frames train (default: the "
                        "demonstrations stage's grasp window, 0.6)")
    t.add_argument("--no-reseed", action="store_true",
                   help="weights: use the running tracker's weight image instead of "
                        "re-seeding the tracker's model on each frame's skin pixels")
    t.set_defaults(func=_train)
    e = sub.add_parser("eval", help="accuracy of a model on (held-out) studio recordings")
    e.add_argument("recordings", metavar="RECORDING", nargs="+")
    e.add_argument("--model", default=None, help="model file (default: the bundled one)")
    e.add_argument("--ellipse", choices=("truth", "track"), default="track",
                   help="hand regions from tracking (default) or from the studio's truth")
    e.set_defaults(func=_eval)
    b = sub.add_parser("barrett", help="print the grasp type -> Barrett configuration table")
    b.add_argument("--config", default=None, help="a TOML file (default: packaged / "
                                                  "$DEMOGRASP_BARRETT)")
    b.set_defaults(func=_barrett)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def _size(text: str) -> tuple[int, int]:
    from demograsp.errors import DemograspError

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise DemograspError(f"--size must be WxH, e.g. 32x32, not {text!r}") from None
    return w, h


def _train(args: argparse.Namespace) -> int:
    from demograsp.posture.training import per_demo_accuracy, train_posture

    model, s = train_posture(args.recordings, input=args.input, ellipse=args.ellipse,
                             augment=args.augment, n_components=args.components,
                             classifier=args.classifier, size=_size(args.size),
                             scale=args.scale, rotate=args.rotate,
                             features=args.features, hog_cell=args.hog_cell,
                             reseed=args.input != "pixels" and not args.no_reseed,
                             n_neighbors=args.neighbors, grow=args.grow, norm=args.norm,
                             whiten=args.whiten,
                             window_s=args.window, progress=True)
    fa, da = per_demo_accuracy(model, s.X[args.input], s.y, s.demo)
    model.save(args.out, trained_on=[Path(r).name for r in args.recordings], ellipse=args.ellipse)
    counts = {c: int((s.y == c).sum()) for c in model.classes_}
    print(f"trained on {len(s)} frames of {len(set(s.demo))} demonstrations {counts}; "
          f"training accuracy {fa:.3f} per frame, {da:.3f} per demonstration -> {args.out}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from demograsp.posture import EigenHands, load_bundled_model
    from demograsp.posture.training import (PostureSamples, per_demo_accuracy,
                                            recording_samples)

    model = EigenHands.load(args.model) if args.model else load_bundled_model()
    s = PostureSamples.concat([recording_samples(r, (model.input,), model.size, model.scale,
                                                 model.rotate, index=k, progress=True,
                                                 ellipse=args.ellipse, reseed=model.reseed,
                                                 model=model)
                               for k, r in enumerate(args.recordings)])
    fa, da = per_demo_accuracy(model, s.X[model.input], s.y, s.demo)
    print(f"{len(s)} frames, {len(set(s.demo))} demonstrations: accuracy {fa:.3f} per frame, "
          f"{da:.3f} per demonstration")
    return 0


def _barrett(args: argparse.Namespace) -> int:
    from demograsp.posture.barrett import config_path, load_barrett_map

    table = load_barrett_map(args.config)
    print(f"# {config_path(args.config)}")
    print(f"{'grasp type':14s} {'spread':>7s}  fingers (rad)        preshape (rad)")
    for name, c in table.items():
        print(f"{name:14s} {c.spread_rad:7.3f}  " + " ".join(f"{v:5.2f}" for v in c.fingers_rad)
              + "     " + " ".join(f"{v:5.2f}" for v in c.preshape_rad))
    return 0
