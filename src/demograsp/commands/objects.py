"""`demograsp objects add|list|find|locate`: the SIFT object database (demograsp.objects)."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "objects", help="SIFT object models: add training images, find objects",
        description="Train SIFT models of the known objects (a database folder with one "
                    "subfolder per object) and find / locate them in images and recordings.")
    sub = p.add_subparsers(dest="objects_command", metavar="ACTION")

    a = sub.add_parser("add", help="add training images of an object to the database")
    a.add_argument("name", metavar="NAME")
    a.add_argument("images", metavar="IMAGE", nargs="+")
    a.add_argument("--db", required=True, metavar="DIR", help="database folder")
    a.add_argument("--depth-m", type=float, default=None,
                   help="reference point's horizontal depth behind the visible surface "
                        "(default: from the scene for bottle/box/book, else 0)")
    a.add_argument("--z-m", type=float, default=None,
                   help="fix the reference point's height in the robot frame")
    a.add_argument("--replace", action="store_true", help="drop the object's old images")
    a.set_defaults(func=_add)

    ls = sub.add_parser("list", help="list the objects of a database")
    ls.add_argument("--db", required=True, metavar="DIR")
    ls.set_defaults(func=_list)

    f = sub.add_parser("find", help="find the known objects in one image")
    f.add_argument("image", metavar="IMAGE")
    f.add_argument("--db", required=True, metavar="DIR")
    f.add_argument("--min-inliers", type=int, default=12)
    f.add_argument("--json", metavar="OUT", help="write the detections as JSON")
    f.set_defaults(func=_find)

    lo = sub.add_parser("locate", help="locate the known objects of a recording in 3D")
    lo.add_argument("recording", metavar="RECORDING")
    lo.add_argument("--db", "--objects", dest="db", required=True, metavar="DIR")
    lo.add_argument("--frames", default="", help="frame indices to look at, e.g. 0,5 "
                    "(default: the rest frames before the hand moves)")
    lo.add_argument("--json", metavar="OUT", help="write the poses as JSON")
    lo.set_defaults(func=_locate)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def _add(args: argparse.Namespace) -> int:
    from demograsp.objects import ObjectDatabase, ObjectInfo

    info = None
    if args.depth_m is not None or args.z_m is not None:
        base = ObjectInfo.default_for(args.name)
        info = ObjectInfo(base.shape, base.size,
                          base.depth_m if args.depth_m is None else args.depth_m, args.z_m)
    model = ObjectDatabase(args.db).add(args.name, args.images, info=info,
                                        replace=args.replace)
    print(f"{model.name}: {len(model.views)} view(s), {model.n_keypoints} SIFT keypoints "
          f"-> {args.db}")
    return 0


def _list(args: argparse.Namespace) -> int:
    from demograsp.objects import ObjectDatabase

    db = ObjectDatabase.open(args.db)
    for m in db.models():
        print(f"{m.name:16s} {len(m.views):3d} view(s) {m.n_keypoints:6d} keypoints "
              f"depth {m.info.depth_m:.3f} m")
    return 0


def _find(args: argparse.Namespace) -> int:
    import cv2

    from demograsp.errors import DemograspError
    from demograsp.io import write_json
    from demograsp.objects import ObjectDatabase, find_objects

    img = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if img is None:
        raise DemograspError("OpenCV cannot read this image", args.image)
    dets = find_objects(img, ObjectDatabase.open(args.db), min_inliers=args.min_inliers)
    print(f"{'object':16s} {'inliers':>7s} {'matches':>7s}  centre (px)   view")
    for d in dets:
        c = d.center
        print(f"{d.name:16s} {d.inliers:7d} {d.matches:7d}  {c[0]:6.1f} {c[1]:6.1f}  {d.view}")
    if not dets:
        print("(no known object found)")
    if args.json:
        write_json(args.json, [{"object": d.name, "view": d.view, "inliers": d.inliers,
                                "matches": d.matches, "corners": d.corners.tolist(),
                                "homography": d.homography.tolist()} for d in dets])
    return 0


def _locate(args: argparse.Namespace) -> int:
    from demograsp.errors import DemograspError
    from demograsp.io import write_json
    from demograsp.objects import ObjectDatabase, locate_in_recording
    from demograsp.recording import Recording

    try:
        frames = [int(v) for v in str(args.frames).split(",") if v.strip()]
    except ValueError:
        raise DemograspError(f"--frames must be comma-separated integers, not {args.frames!r}")
    locs = locate_in_recording(Recording.open(args.recording), ObjectDatabase.open(args.db),
                               frames or None)
    print(f"{'object':16s} {'x':>7s} {'y':>7s} {'z':>7s} {'yaw':>6s} {'points':>6s} inliers")
    for l in locs:
        print(f"{l.name:16s} {l.x:7.3f} {l.y:7.3f} {l.z:7.3f} {l.yaw:6.2f} {l.n_points:6d} "
              f"{l.detection.inliers:7d}")
    if not locs:
        print("(no known object located)")
    if args.json:
        write_json(args.json, [{"object": l.name, **l.pose(), "points": l.n_points,
                                "inliers": l.detection.inliers} for l in locs])
    return 0
