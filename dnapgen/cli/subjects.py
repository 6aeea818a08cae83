"""``dnapgen subjects`` (synthetic subject profiles) and ``dnapgen pool-knots`` (knot
statistics pooled across subjects)."""

from __future__ import annotations

import sys

from .generate import _check_subject_count, _options

def run(args, manager, command) -> int:
    from ..subjects import make_subjects, write_subjects
    _check_subject_count(args.n, args.out)
    subs = make_subjects(args.from_profile, args.n, args.seed, source=args.source,
                         manager=manager, spread=args.spread,
                         **_options(args.source_option, "--source-option"),
                         first=args.first)
    paths = write_subjects(subs, args.out, force=args.force)
    print(f"dnapgen: wrote {len(paths)} subject profiles to {args.out}", file=sys.stderr)
    return 0


def run_pool_knots(args, manager, command) -> int:
    from pathlib import Path
    from ..outputs import Output
    from ..profile import owns_profile_file
    from ..subjects import pool_profiles
    out = Path(args.out)
    atomic = Output(out, is_dir=False, force=args.force, owned=owns_profile_file,
                    inputs=args.profiles)
    try:
        pooled = pool_profiles(args.profiles, name=args.name or out.stem, command=command)
        atomic.tmp.write_text(pooled.to_json())
        atomic.commit()
    except BaseException:
        atomic.abort()
        raise
    print(f"dnapgen: pooled knot statistics of {len(args.profiles)} profiles into {out}",
          file=sys.stderr)
    return 0
