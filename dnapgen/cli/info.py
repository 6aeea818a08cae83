"""``dnapgen plugins`` and ``dnapgen profiles``: what is installed, without generating."""

from __future__ import annotations

import json
import sys

from ..errors import DnapgenError

def run_plugins(args) -> int:
    m = _lenient_manager(args.plugins_dir)
    desc = m.describe()
    print(json.dumps(desc, indent=1))
    problems = [f"plugin {d['name']!r} ({d['origin']}) is broken: {d['error']}"
                for d in desc if d["status"] != "ok"]
    from ..plugins import ENV_ALLOW
    problems += [f"{ENV_ALLOW} names {n!r}, which no installed plugin or plugin file has"
                 for n in m.unknown_allowed]
    for line in problems:
        print(f"dnapgen: {line}", file=sys.stderr)
    if problems:
        print(f"dnapgen: {len(problems)} plugin problem(s); the broken plugins' components "
              "are not available", file=sys.stderr)
    return 1 if problems and args.check else 0


def run_profiles(args) -> int:
    from ..profile import load_profile, shipped_profiles
    for name, path in shipped_profiles().items():
        try:
            p = load_profile(path)
            print(f"{name:12s} {p.plant['name']:8s} {p.unit:5s} {p.description}")
        except DnapgenError as exc:
            print(f"{name:12s} INVALID: {exc}")
    return 0


def _lenient_manager(plugins_dir):
    """For `dnapgen plugins`: list healthy plugins even when one is broken."""
    from ..plugins import Manager
    return Manager(plugins_dir, strict=False)
