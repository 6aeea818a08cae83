"""Multi-DOF plants: a hand that follows a generated 2-D path (see docs/pointing2d.md).

The DNAP drives the ballistic progress along the path: the along-axis motion is the 1-D
engine's, through the profile's own (calibrated) 1-DOF plant, and the perpendicular channel
bends it into a 2-D path. A multi-DOF plant (``dof > 1``; e.g. a planar arm) then realises
that hand path exactly: joint angles by its inverse kinematics, joint rates and
accelerations from the path's exact velocity and acceleration through its Jacobian, and
joint torques by its inverse dynamics on every sample. The actuation is thereby split across
the joints as the arm's dynamics require; the work each joint does is reported
(:func:`joint_work`, integrated over the motion between the samples), and the balance
sum_i tau_i q_i' = d/dt KE + q'^T B q' holds on every sample.

A multi-DOF plant provides ``dof``, ``joints`` (names), ``limits`` ((dof, 2) rad),
``follow(p, v, a) -> (q, qd, qdd)``, ``fk(q) -> (hand, elbow-like inner joint positions)``,
``inverse(q, qd, qdd) -> tau``, ``kinetic_energy(q, qd)``, ``dissipation(qd)`` and
``params()``, all on arrays with the sample axis first (metres, radians, N m).
"""

from __future__ import annotations

import numpy as np

from .errors import DnapgenError, PluginError
from .lateral import HERMITE5
from .plugins import get_manager

MULTIDOF_METHODS = ("follow", "fk", "inverse", "kinetic_energy", "dissipation", "params")
DEFAULT_ORIGIN_M = (0.0, 0.40)  # hand in front of the shoulder, elbow about 90 degrees
DEFAULT_M_PER_UNIT = 0.00025  # 0.25 mm of hand travel per screen pixel (about 1:1 at 100 dpi)
LIMIT_TOL = 1e-12


def make_multidof_plant(name: str | None, params: dict | None = None, manager=None):
    """The registered plant ``name`` built with ``params``; it must have ``dof > 1``.
    Without a name, the first registered plant whose class declares ``dof > 1``."""
    manager = manager or get_manager()
    if name is None:
        multi = [c for c in manager.components["plant"].values()
                 if int(getattr(c.obj, "dof", 1)) > 1]
        if not multi:
            raise DnapgenError("no multi-DOF plant is registered (dof > 1); install or load "
                               "one (see `dnapgen plugins`), or name it with --plant")
        name = multi[0].name
    comp = manager.get("plant", name)
    try:
        plant = comp.obj(**(params or {}))
    except (TypeError, ValueError) as exc:
        raise DnapgenError(f"plant {name!r}: bad parameters {params}: {exc}") from None
    if int(getattr(plant, "dof", 1)) < 2:
        raise DnapgenError(f"plant {name!r} has one degree of freedom; a hand that follows a "
                           "2-D path needs a multi-DOF plant (dof > 1)")
    miss = [m for m in MULTIDOF_METHODS if not callable(getattr(plant, m, None))]
    if miss:
        raise PluginError(f"plant {name!r} of plugin {comp.plugin!r} lacks {', '.join(miss)} "
                          "(a multi-DOF plant needs follow, fk, inverse, kinetic_energy, "
                          "dissipation and params)")
    return plant


def hand_mapping(plan2d, origin=DEFAULT_ORIGIN_M, m_per_unit=DEFAULT_M_PER_UNIT, y_down=True,
                 centre=None):
    """(centre, origin, matrix): hand = origin + matrix @ (xy - centre), metres. ``centre``
    (output unit) defaults to the centroid of the tasks' start and target points; with
    ``y_down`` (screen coordinates) moving the pointer up the screen moves the hand forward."""
    if not (np.isfinite(m_per_unit) and m_per_unit > 0):
        raise DnapgenError(f"metres per output unit {m_per_unit} must be a positive number")
    if centre is None:
        pts = np.array([t.start for t in plan2d.tasks2d] + [t.target for t in plan2d.tasks2d])
        centre = pts.mean(axis=0)
    A = m_per_unit * np.diag([1.0, -1.0 if y_down else 1.0])
    return np.asarray(centre, float), np.asarray(origin, float), A


def joint_trajectories(plant, plan2d, chunk, mapping=None) -> dict:
    """Joint columns of a 2-D chunk (from ``plan2d.chunk``): q, qd, qdd, tau (n, dof), hand
    and inner joint positions (n, 2) m, and the IK error |fk(q) - hand| (m) per sample.
    A path that leaves the joint limits is a DnapgenError naming the fix."""
    mapping = mapping if mapping is not None else hand_mapping(plan2d)
    p, v, a = _sample_hand(plan2d, chunk, mapping)
    q, qd, qdd = plant.follow(p, v, a)
    lim = np.asarray(plant.limits, float)
    bad = (q < lim[:, 0] - LIMIT_TOL) | (q > lim[:, 1] + LIMIT_TOL)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise DnapgenError(f"the hand path needs {plant.joints[j]} angle {q[i, j]:.3f} rad, "
                           f"outside its limits {lim[j].tolist()}; move the hand origin or "
                           "lower the metres per output unit")
    tau = plant.inverse(q, qd, qdd)
    hand, inner = plant.fk(q)
    return {"q": q, "qd": qd, "qdd": qdd, "tau": tau, "hand": hand, "inner": inner,
            "target_hand": p, "ik_error": np.hypot(*(hand - p).T)}


def _hermite_at(s):
    """Basis values and first and second derivatives (3, 6, len(s)) at ``s`` in [0, 1]."""
    out = np.empty((3, 6, s.size))
    for d in range(3):
        c = HERMITE5
        for _ in range(d):
            c = c[:, 1:] * np.arange(1, c.shape[1])
        out[d] = np.stack([np.polyval(row[::-1], s) for row in c])
    return out


def joint_work(plant, plan2d, chunk, mapping=None, nodes: int = 4) -> dict:
    """Per trial of a 2-D chunk (from ``plan2d.chunk``): the work each joint's torque does
    (J, (n, dof)), the kinetic energy change, the viscous loss and the gross work
    (sum over joints of the integral of |tau_i q_i'|).

    The power is integrated over the motion between the samples, not over the samples
    alone: on each output interval the along-axis displacement is the quintic with the two
    samples' displacement, velocity and acceleration (the corrector's minimum-jerk quintic
    exactly, the ballistic phase to the accuracy of the integrator that wrote the samples,
    which lands a sample on the hand-over), carried through the path, the inverse kinematics
    and the inverse dynamics as the samples are, at ``nodes`` Gauss-Legendre points. The
    trapezoid rule on the samples instead errs by O(dt^2) (about 5e-3 of the peak kinetic
    energy at 500 Hz on 50 ms corrections)."""
    centre, origin, A = mapping if mapping is not None else hand_mapping(plan2d)
    tr, sa = chunk.trials, chunk.samples
    trial, t = sa["trial"], sa["t"]
    h = np.diff(t)
    iv = np.flatnonzero((trial[1:] == trial[:-1]) & (h > 0))
    xg, wg = np.polynomial.legendre.leggauss(int(nodes))
    sg, wg = 0.5 * (xg + 1.0), 0.5 * wg
    H = _hermite_at(sg)
    hk = h[iv][:, None]
    ends = [sa["theta"][iv], hk[:, 0] * sa["omega"][iv], hk[:, 0] ** 2 * sa["accel"][iv],
            hk[:, 0] ** 2 * sa["accel"][iv + 1], hk[:, 0] * sa["omega"][iv + 1],
            sa["theta"][iv + 1]]
    E = np.stack(ends, axis=1)  # (m, 6)
    th = (E @ H[0]).ravel()
    om = (E @ H[1] / hk).ravel()
    ac = (E @ H[2] / hk ** 2).ravel()
    tn = (t[iv][:, None] + hk * sg[None, :]).ravel()
    row = np.repeat(np.searchsorted(tr["trial"], trial[iv]), sg.size)
    x, y, vx, vy, ax, ay = plan2d.path_state(chunk, row, tn, th, om, ac)
    p = origin + (np.column_stack([x, y]) - centre) @ A.T
    q, qd, qdd = plant.follow(p, np.column_stack([vx, vy]) @ A.T, np.column_stack([ax, ay]) @ A.T)
    tau = plant.inverse(q, qd, qdd)
    w = (hk * wg[None, :]).ravel()
    power = tau * qd
    n = tr["trial"].size

    def per_trial(f):
        if f.ndim == 1:
            return np.bincount(row, f * w, minlength=n)
        return np.column_stack([np.bincount(row, f[:, i] * w, minlength=n)
                                for i in range(f.shape[1])])

    ends_q, ends_qd, _ = plant.follow(*_sample_hand(plan2d, chunk, (centre, origin, A)))
    ke = plant.kinetic_energy(ends_q, ends_qd)
    first = np.searchsorted(trial, tr["trial"])
    last = np.r_[first[1:], trial.size] - 1
    return {"trial": tr["trial"], "joint_work": per_trial(power),
            "kinetic_change": ke[last] - ke[first],
            "viscous_loss": per_trial(plant.dissipation(qd)),
            "gross_work": per_trial(np.abs(power).sum(1))}


def _sample_hand(plan2d, chunk, mapping):
    centre, origin, A = mapping
    s = chunk.samples
    vx, vy, ax, ay = plan2d.derivatives(chunk)
    p = origin + (np.column_stack([s["x"], s["y"]]) - centre) @ A.T
    return p, np.column_stack([vx, vy]) @ A.T, np.column_stack([ax, ay]) @ A.T


JOINT_SAMPLE_COLUMNS = ("hand_x_m", "hand_y_m")  # + q_, qd_, qdd_, tau_<joint>


def joint_columns(plant) -> tuple:
    cols = []
    for j in plant.joints:
        cols += [f"q_{j}", f"qd_{j}", f"qdd_{j}", f"tau_{j}"]
    return tuple(cols) + JOINT_SAMPLE_COLUMNS


class ArmPlan:
    """A 2-D plan whose chunks also carry the joint trajectories of a multi-DOF plant (its
    hand on the cursor path): samples gain q_/qd_/qdd_/tau_<joint> (rad, rad/s, rad/s^2,
    N m) and hand_x_m, hand_y_m (m, in the arm's plane, shoulder at the origin)."""

    def __init__(self, plan2d, plant=None, plant_params=None, origin=DEFAULT_ORIGIN_M,
                 m_per_unit=DEFAULT_M_PER_UNIT, y_down=True, centre=None, manager=None):
        self.plan2d = plan2d
        self.plant = make_multidof_plant(plant, plant_params, manager)
        self.plant_name = plant if plant is not None else self.plant.name
        self.mapping = hand_mapping(plan2d, origin, m_per_unit, y_down, centre)
        self.m_per_unit = float(m_per_unit)
        self.y_down = bool(y_down)

    @property
    def n_trials(self):
        return self.plan2d.n_trials

    def manifest(self, command=None, bvh=None) -> dict:
        m = self.plan2d.manifest(command)
        centre, origin, _ = self.mapping
        m["arm"] = {"plant": self.plant_name, "params": self.plant.params(),
                    "joints": list(self.plant.joints), "hand_origin_m": origin.tolist(),
                    "path_centre": centre.tolist(), "m_per_unit": self.m_per_unit,
                    "y_down": self.y_down, "columns": list(joint_columns(self.plant)),
                    **({"bvh": bvh} if bvh else {})}
        return m

    def chunk(self, start, stop):
        c = self.plan2d.chunk(start, stop)
        j = joint_trajectories(self.plant, self.plan2d, c, self.mapping)
        extra = {}
        for i, name in enumerate(self.plant.joints):
            for k in ("q", "qd", "qdd", "tau"):
                extra[f"{k}_{name}"] = j[k][:, i]
        extra["hand_x_m"], extra["hand_y_m"] = j["hand"][:, 0], j["hand"][:, 1]
        c.samples.update(extra)
        return c

    def iter_chunks(self, chunk_size=2000):
        n = self.n_trials
        for a in range(0, n, int(chunk_size)):
            yield self.chunk(a, min(n, a + int(chunk_size)))
