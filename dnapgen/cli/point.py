"""``dnapgen point``: the command line of 2-D pointing (:mod:`dnapgen.pointing`).

Kept apart from :mod:`dnapgen.pointing` so that building the parser imports nothing heavy
(the CLI installs its signal handlers after the parser is built)."""

from __future__ import annotations

from ..errors import DnapgenError


def add_point_parser(sub, task_type, posint, nonneg, rate_type, subject_args):
    """``dnapgen point``: 2-D pointing movements (optionally an arm's joints) exported."""
    g = sub.add_parser("point", help="generate 2-D pointing movements (cursor paths) and export")
    g.add_argument("--profile", default="default", help="shipped profile name or JSON path")
    g.add_argument("--from", dest="from_", action="append", default=[], metavar="X,Y",
                   help="start point (output unit, e.g. screen px); repeatable, paired with --to")
    g.add_argument("--to", action="append", default=[], metavar="X,Y", help="target centre")
    g.add_argument("--width", action="append", type=float, default=[], metavar="W",
                   help="target width (one for all tasks, or one per --to)")
    g.add_argument("--ring", type=posint, metavar="N",
                   help="ISO 9241-9 ring of N (odd) targets instead of --from/--to")
    g.add_argument("--diameter", type=float, default=400.0, help="ring diameter (default 400)")
    g.add_argument("--centre", default="0,0", metavar="X,Y", help="ring centre (default 0,0)")
    g.add_argument("--scale", type=float, help="profile unit per output unit (default: the "
                   "profile's fit scale, 0.0025 rad per px for the shipped default)")
    g.add_argument("--trials", type=posint, default=10, help="trials per task (default 10)")
    g.add_argument("--seed", type=nonneg, default=0, help="population seed (default 0)")
    g.add_argument("--rate", type=rate_type, default=500.0, help="output rate, Hz (default 500)")
    g.add_argument("--chunk-size", type=posint, default=2000)
    subject_args(g, alone="paths", per="each with its own along-axis and perpendicular "
                 "channels; --trials per subject per task")
    g.add_argument("--arm", metavar="PLANT", help="a multi-DOF plant whose hand follows the "
                   "paths (e.g. arm2): adds joint angles and torques, BVH of the arm")
    g.add_argument("--arm-param", action="append", default=[], metavar="NAME=VALUE")
    g.add_argument("--hand-origin", default="0,0.4", metavar="X,Y",
                   help="hand position (m, shoulder at 0,0) of the paths' centre (default 0,0.4)")
    g.add_argument("--m-per-unit", type=float, default=0.00025,
                   help="hand metres per output unit (default 0.00025: 0.25 mm per px)")
    g.add_argument("--bvh-unit", default="m", help="BVH length unit: m (default), cm, mm")
    g.add_argument("--bvh-up", default="Y", help="BVH up axis: Y (default) or Z")
    g.add_argument("--bvh-plane", default="horizontal", help="arm plane: horizontal (default) "
                   "or vertical")
    g.add_argument("--bvh-takes", default="hold", help="hold (one take, blended hold frames "
                   "between trials; default) or trial (one file per trial)")
    g.add_argument("--bvh-hold", type=float, default=0.25, help="hold between trials, s (default 0.25)")
    g.add_argument("--out", required=True, help="output path (its suffix names the format)")
    g.add_argument("--format", help="exporter name, overriding the --out suffix")
    g.add_argument("--force", action="store_true", help="replace an existing output")
    g.add_argument("--quiet", action="store_true")
    return g


def run_point(args, manager, command) -> int:
    import sys

    from ..export import write_chunks
    from ..pointing import (SAMPLE_COLUMNS_2D, TRIAL_COLUMNS_2D, Plan2D, _point, ring,
                           tasks_2d)

    if args.ring:
        if args.from_ or args.to:
            raise DnapgenError("give either --ring or --from/--to, not both")
        if len(args.width) != 1:
            raise DnapgenError("--ring needs one --width")
        tasks = ring(args.ring, args.diameter, args.width[0], _point(args.centre, "--centre"))
    else:
        if not args.width:
            raise DnapgenError("give the target width with --width W")
        tasks = tasks_2d(args.from_, args.to, args.width if len(args.width) > 1 else args.width[0])
    subjects = {}
    if args.subjects is not None or args.subject is not None:
        from .generate import _check_subject_count
        if args.subjects:
            _check_subject_count(args.subjects, None)
        subjects = dict(subjects=args.subjects, subject=args.subject, source=args.source,
                        spread=args.spread)
    plan = Plan2D(args.profile, tasks, args.trials, args.seed, args.rate, args.scale,
                  manager=manager, **subjects)
    if args.arm:
        from ..multidof import ArmPlan
        params = {}
        for text in args.arm_param:
            name, _, value = text.partition("=")
            try:
                params[name.strip()] = float(value)
            except ValueError:
                raise DnapgenError(f"--arm-param {text!r} must be NAME=NUMBER") from None
        plan = ArmPlan(plan, args.arm, params, _point(args.hand_origin, "--hand-origin"),
                       args.m_per_unit, manager=manager)
        bvh = {"unit": args.bvh_unit, "up": args.bvh_up, "plane": args.bvh_plane,
               "takes": args.bvh_takes, "hold_s": args.bvh_hold}
        manifest = plan.manifest(command, bvh)
        extra = list(SAMPLE_COLUMNS_2D) + manifest["arm"]["columns"]
    else:
        manifest = plan.manifest(command)
        extra = list(SAMPLE_COLUMNS_2D)
    manifest["extra_sample_columns"] = extra
    manifest["extra_trial_columns"] = list(TRIAL_COLUMNS_2D)
    _check_exporter(args, manager, bool(args.arm))
    name = write_chunks(plan.iter_chunks(args.chunk_size), args.out, manifest, fmt=args.format,
                        force=args.force, manager=manager)
    if not args.quiet:
        print(f"dnapgen: wrote {plan.n_trials} 2-D trials ({name}) to {args.out}", file=sys.stderr)
    return 0


def _check_exporter(args, manager, arm: bool):
    """The chosen exporter must carry the 2-D output: extra columns (``extra_columns``), the
    2-D paths (``paths_2d``) or, with an arm, the arm itself (``arm_output``); otherwise an
    error naming those that do."""
    from ..export import choose_exporter
    comp = choose_exporter(args.out, args.format, manager)

    def fits(c):
        return (getattr(c.obj, "extra_columns", False) or getattr(c.obj, "paths_2d", False)
                or (arm and getattr(c.obj, "arm_output", False)))
    if not fits(comp):
        good = [c.name for c in manager.components["exporter"].values() if fits(c)]
        raise DnapgenError(f"exporter {comp.name!r} does not write 2-D paths"
                           f"{' or an arm' if arm else ''}; choose one of {', '.join(good) or 'none'}"
                           f"{'' if arm else ' (or add --arm for an arm exporter)'}")
