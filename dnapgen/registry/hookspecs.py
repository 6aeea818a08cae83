"""Hook specifications of dnapgen.

Every hook is a ``dnapgen_register_*`` hook that receives a :class:`~dnapgen.plugins.Register`
object and calls one of its methods once per component it provides. Hooks are called once,
when the :class:`~dnapgen.plugins.Manager` loads its plugins, with keyword arguments only.
No hook returns anything; a component name may be registered by one plugin only.

A plugin module looks like this::

    import dnapgen

    @dnapgen.hookimpl
    def dnapgen_register_plants(register):
        register.plant("pendulum", PendulumPlant)

and is declared in its ``pyproject.toml``::

    [project.entry-points.dnapgen]
    pendulum = "my_package.my_module"
"""

from __future__ import annotations

import pluggy

hookspec = pluggy.HookspecMarker("dnapgen")
hookimpl = pluggy.HookimplMarker("dnapgen")

# --------------------------------------------------------------------------------------------
# Plants: the mechanism that the actuation drives.
# --------------------------------------------------------------------------------------------


@hookspec
def dnapgen_register_plants(register) -> None:
    """Register plant factories.

    Called once at load time. Call ``register.plant(name, factory, default=False)`` for each
    plant, where ``factory(**params)`` returns an object following
    :class:`dnapgen.interfaces.Plant` (vectorised ``forward(theta, omega, tau)`` and
    ``inverse(theta, omega, accel)``, ``params()`` returning a JSON-able dict; optional
    ``linear``, ``dof``, ``energy``, ``dissipation``). The factory raises
    :class:`dnapgen.errors.DnapgenError` (or ``TypeError``/``ValueError``) on bad parameters.
    ``default=True`` makes it the plant of commands that name none.

    :param register: the :class:`dnapgen.plugins.Register` of this load.
    """


# --------------------------------------------------------------------------------------------
# Sources: where the DNAP of each subject comes from.
# --------------------------------------------------------------------------------------------


@hookspec
def dnapgen_register_sources(register) -> None:
    """Register DNAP sources.

    Call ``register.source(name, source, default=False)`` where ``source`` follows
    :class:`dnapgen.interfaces.Source`: ``subjects(profile, n, seed, **options)`` returns
    ``n`` subject profiles derived from ``profile`` (a recorded source returns the recorded
    subject itself; a synthetic source draws new DNAPs).

    :param register: the :class:`dnapgen.plugins.Register` of this load.
    """


@hookspec
def dnapgen_register_readers(register) -> None:
    """Register recording readers used by ``dnapgen fit``.

    Call ``register.reader(name, read, suffixes)``: ``read(path)`` returns a list of
    :class:`dnapgen.recording.RecordedTrial` (raising :class:`dnapgen.errors.RecordingError`
    with the file and the problem when the file cannot be read; a single corrupt trial in
    an otherwise readable file is a ``RecordingError`` naming the trial, *returned* in its
    place in the list, so that ``fit`` can skip it and keep the others); ``suffixes`` are the
    file endings (``".sd3"``) the reader is chosen for.

    :param register: the :class:`dnapgen.plugins.Register` of this load.
    """


# --------------------------------------------------------------------------------------------
# Correctors: the feedback controller of the corrective phase.
# --------------------------------------------------------------------------------------------


@hookspec
def dnapgen_register_correctors(register) -> None:
    """Register correctors (the controller that takes over at the end of the ballistic phase).

    Call ``register.corrector(name, factory, default=False)``; ``factory(**settings)``
    returns an object following :class:`dnapgen.interfaces.Corrector`: a closed-form
    ``reference`` (``closed_form = True``), evaluated in numpy-vectorised blocks of samples,
    or a feedback law ``torque`` on the delayed observed state (``closed_form = False``),
    integrated with the plant. An optional ``rest(plan)`` (the time from which the reference
    is at rest, and where) lets the engine fill those samples without calling it; an
    optional ``latency(plan)`` is rest before onset; optional ``calibrate``,
    ``for_subject`` and ``summary`` serve ``dnapgen fit`` and subject sources.

    :param register: the :class:`dnapgen.plugins.Register` of this load.
    """


# --------------------------------------------------------------------------------------------
# Exporters: where a population goes.
# --------------------------------------------------------------------------------------------


@hookspec
def dnapgen_register_exporters(register) -> None:
    """Register exporters.

    Call ``register.exporter(name, factory, suffixes, options=None)``; ``factory()`` returns
    an object following :class:`dnapgen.interfaces.Exporter` (``open(path, manifest, *,
    force=False, options=None)`` returning a writer with ``write(chunk)``, ``close()`` and
    ``abort()``; optional ``read``, ``write_partition``, ``finalize``). ``suffixes`` choose
    the exporter from ``--out`` (``".csv"``, ``"/"`` for a directory); ``options`` declares
    its options (name -> :class:`dnapgen.interfaces.Option`), given as
    ``--exporter-option NAME=VALUE``. The guide: ``docs/plugins.md``.

    :param register: the :class:`dnapgen.plugins.Register` of this load.
    """
