"""``dnapgen fit``: a subject profile from recordings."""

from __future__ import annotations

import math
import warnings

import numpy as np

def run(args, manager, command) -> int:
    from pathlib import Path
    from ..fit import fit_profile
    from ..outputs import Output
    from ..profile import owns_profile_file
    out = Path(args.out)
    atomic = Output(out, is_dir=False, force=args.force, owned=owns_profile_file,
                    inputs=args.recordings)
    scale, unit, unit_note = args.scale, args.unit, None
    if scale is None:
        from ..units import RECORDING
        scale, unit = 1.0, unit or RECORDING
        unit_note = ("no --scale: fitted in the recordings' own displacement unit (pixels "
                     f"for GoFitts traces), named {unit!r}: this profile's D, W, alpha and "
                     "theta are in that unit; pass --scale K --unit NAME (e.g. --scale "
                     "0.0025 --unit rad) to fit in another unit")
    elif unit is None:
        unit = "rad"
        unit_note = (f"--scale {scale:g} without --unit: the profile's unit is named 'rad'; "
                     "pass --unit NAME if the scaled displacements are in another unit")
    try:
        profile = fit_profile(args.recordings, plant=args.plant,
                              plant_params=dict(args.plant_param), scale=scale,
                              unit=unit, name=args.name or out.stem, reader=args.reader,
                              strict=args.strict, manager=manager, command=command,
                              rules=args.rules, cutoff=args.cutoff, order=args.order,
                              onset_frac=args.onset_frac, dnap=args.dnap, smooth=args.smooth,
                              progress=not args.quiet,
                              **({"corrector": args.corrector} if args.corrector else {}))
        if unit_note:  # said once the fit stands, so that a bad input stays one line
            warnings.warn(unit_note)
        atomic.tmp.write_text(profile.to_json())
        atomic.commit()
    except BaseException:
        atomic.abort()
        raise
    _print_fit(profile, manager)
    _check_fit_stalls(profile, manager)
    return 0


def _check_fit_stalls(profile, manager, trials=40):
    """Simulate the fitted profile on its calibrated tasks (seed 0) and warn when it stalls
    often through its plant."""
    import warnings as _w
    from ..generate import Plan, warn_if_stalling
    with _w.catch_warnings():
        _w.simplefilter("ignore")  # the plant's own warnings were shown by the fit
        plan = Plan(profile, trials=trials, seed=0, manager=manager)
        status = np.concatenate([c.trials["status"] for c in plan.iter_chunks(2000)])
    from ..engine import STATUS
    warn_if_stalling(int(np.sum(status == STATUS.index("stalled"))), status.size, profile.name,
                     profile.plant["name"], advice=f"; {trials} trials per calibrated task, seed 0",
                     own_plant=True)


def _err(heldout):
    """Held-out ballistic-duration error, or why there is none."""
    e = heldout.get("median_abs_rel_error_t_ballistic")
    if e is None or e != e or e == float("inf"):
        return f"none ({heldout.get('stalled_share', 1):.0%} of held-out trials stall)"
    return f"{e:.3f}"


def _print_fit(p, manager):
    from ..components import make_corrector
    from ..interfaces import optional

    d = p.diagnostics
    c = d.get("corrector", {})
    print(f"profile {p.name!r}: {d['trials_used']} trials used, {d['trials_skipped']} skipped; "
          f"displacements in {p.unit!r}")
    print(f"  alpha_hat = {p.alpha_model.a:.4g} D^{p.alpha_model.b:.4g} + {p.alpha_model.c:.4g} ID"
          f"   r2 even {d['alpha_model']['r2_even']:.3f} odd {d['alpha_model']['r2_odd']:.3f}")
    print(f"  lam_hat   = {p.lam_model.d:.4g} ID^{p.lam_model.e:.4g} + {p.lam_model.f:.4g} D"
          f"   held-out t_ballistic error {_err(d['lam_model']['heldout'])}"
          f" (max tau / alpha: {_err(d['lam_model_alternative']['heldout'])})")
    law = "lam_hat exp(eps)" if p.noise.lambda_law == "log" else "lam_hat (1 + eps)"
    k = p.noise.alpha_sd_exponent
    sd_law = f" (D / {math.sqrt(p.tasks['D_range'][0] * p.tasks['D_range'][1]):.3g})^{k:.2f}" if k else ""
    print(f"  sigma_alpha {p.noise.sigma_alpha:.3f}{sd_law}  sigma_lambda {p.noise.sigma_lambda:.3f}"
          f" (lam = {law})  (the subject's; {len(d.get('warnings', []))} warning(s) on stderr)")
    corrector = make_corrector(manager, p.corrector["name"], p.corrector["settings"])
    summary = optional(corrector, "summary")
    if summary is not None:
        for line in summary(c):
            print(f"  {line}")
    else:
        s = p.corrector["settings"]
        if s:
            items = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                              for k, v in s.items())
            print(f"  corrector {p.corrector['name']}: {items}")
    h = d["handover_velocity_ratio"]
    print(f"  hand-over velocity ratio: recorded median {h['recorded_median']:.2f} "
          f"IQR {h['recorded_iqr'][0]:.2f}-{h['recorded_iqr'][1]:.2f}, simulated {h['simulated_median']:.2f}")

