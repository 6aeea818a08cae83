"""Export benchmarks (run by hand, not a test).

1. Peak RSS of ``dnapgen generate ... --out x.parquet --quiet`` for two population sizes,
   each in its own subprocess (``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` of a
   fresh wrapper process, so the runs do not share a maximum). Streaming holds when the
   larger run's peak is within 1.5x of the smaller's.
2. Throughput (samples/s) of each exporter on one in-memory population, next to the bare
   library writing the same table: pyarrow ``parquet.write_table`` and ``csv.write_csv`` of
   the finished Arrow tables (built before timing, with the exporters' schemas, labels and
   writer settings: snappy, dictionary phase/status, 2^20-row groups; CSV without quoting),
   Parquet also with its files fsynced (the exporter's output is durable when it returns:
   its commit fsyncs every file and directory, which the bare call does not; an untimed
   check compares the bare files byte for byte with the exporter's part files),
   pandas ``to_csv`` for scale,
   ``mcap_protobuf`` ``Writer.write_message`` of the same two messages per sample,
   ``numpy.savetxt`` of the BVH frame matrix) and, for MCAP, the bare ``mcap``
   ``Writer.add_message`` of the same messages pre-built (serialised before timing; the
   same 1 MiB zstd chunks and registered schemas as the exporter). The pre-built messages
   use the exporter's timeline, so they are the exporter's own messages: an untimed check
   compares them byte for byte with the exporter's file. Exporter and bare library run
   alternately, ``--repeat`` times each (best wall time of each; the CPU-time ratio is kept
   too), each side's previous output removed before its timed call, not inside it; the
   slow pandas row runs once.

Usage::

    python benchmarks/bench_export.py                 # RSS 20k vs 1M trials (~10 min, 20 GB of temporary disk), 1000/task
    python benchmarks/bench_export.py --rss-trials 2000 20000 --throughput-trials 50
    python benchmarks/bench_export.py --skip-rss
    python benchmarks/bench_export.py --skip-rss --exporters parquet --repeat 5

Outputs go to a temporary directory (``--workdir`` to choose) and are deleted after each
run; 1,000,000 trials of the default profile at 500 Hz are about 7.9e8 samples (~20 GB of
Parquet, a few minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RSS_WRAPPER = (
    "import resource, subprocess, sys, time\n"
    "t = time.perf_counter()\n"
    "r = subprocess.run(sys.argv[1:])\n"
    "dt = time.perf_counter() - t\n"
    "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, dt)\n"
)
TASK = "0.5,0.1"


def dnapgen_exe() -> str:
    exe = Path(sys.executable).with_name("dnapgen")
    return str(exe) if exe.exists() else "dnapgen"


def peak_rss(trials: int, workdir: Path) -> dict:
    out = workdir / f"rss-{trials}.parquet"
    cmd = [dnapgen_exe(), "generate", "--task", TASK, "--trials", str(trials), "--out",
           str(out), "--quiet"]
    res = subprocess.run([sys.executable, "-c", RSS_WRAPPER, *cmd], capture_output=True,
                         text=True, check=True)
    rc, kb, wall = res.stdout.split()
    if int(rc) != 0:
        raise SystemExit(f"dnapgen failed ({rc}): {res.stderr}")
    man = json.loads((out / "manifest.json").read_text())
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    shutil.rmtree(out)
    rows = man["dataset"]["rows"]
    return {"trials": trials, "samples": rows["samples"], "peak_rss_mb": int(kb) / 1024,
            "wall_s": float(wall), "bytes": size, "partitions": len(man["dataset"]["partitions"]),
            "command": " ".join(cmd[1:]).replace(str(workdir) + "/", "")}


def best(fn, repeat, before=lambda fn: None):
    times = []
    for _ in range(repeat):
        before(fn)
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times), statistics.median(times)


def best_interleaved(fa, fb, repeat, before=lambda fn: None):
    """Best wall and CPU (process) times of ``fa`` and ``fb`` run alternately (a, b, a, b,
    ...), so that both sides see the same load on a shared machine; ``before(fn)`` runs
    untimed before each call (removing that side's previous output)."""
    wall = {fa: [], fb: []}
    cpu = {fa: [], fb: []}
    for _ in range(repeat):
        for fn in (fa, fb):
            before(fn)
            t, c = time.perf_counter(), time.process_time()
            fn()
            wall[fn].append(time.perf_counter() - t)
            cpu[fn].append(time.process_time() - c)
    return min(wall[fa]), min(wall[fb]), min(cpu[fa]), min(cpu[fb])


def throughput(trials_per_task: int, workdir: Path, repeat: int, only=None) -> list[dict]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    import dnapgen
    from dnapgen_bvh import ELBOW_CHANNEL, N_CHANNELS, grid_mask
    from dnapgen_parquet import ROW_GROUP_ROWS

    pop = dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.05)], trials=trials_per_task,
                           seed=1)
    n = len(pop.samples)
    rows = []

    def fresh(name):
        p = workdir / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
        return p

    def exporter(name, suffix):
        def run():
            dnapgen.export(pop, fresh(f"exp{suffix}"), format=name, chunk_size=2000)
        run.out = f"exp{suffix}"
        return run

    def before(fn):
        """Each side's previous output is removed before its timed call, not inside it:
        removing a file the exporter has made durable (fsynced, so its blocks are allocated
        and, with ``discard``, trimmed) costs tens of ms, while the bare library's file of
        the previous call is usually still only in the page cache and goes for free."""
        if getattr(fn, "out", None):
            fresh(fn.out)

    # the bare libraries get the finished Arrow tables (built before timing, with the
    # exporters' own schemas and labels) and the exporters' own writer settings
    from dnapgen_parquet import SAMPLES_SCHEMA, TRIALS_SCHEMA
    import pyarrow.csv as pacsv

    def arrow_tables(strings):
        out = {}
        for name, df, schema in (("samples", pop.samples, SAMPLES_SCHEMA),
                                 ("trials", pop.trials, TRIALS_SCHEMA)):
            tab = pa.Table.from_pandas(df, preserve_index=False)
            if strings:  # CSV writes the phase / status labels as text
                cols = [c.cast(pa.string()) if pa.types.is_dictionary(c.type) else c
                        for c in tab.columns]
                tab = pa.table(cols, names=tab.column_names)
            else:
                tab = tab.cast(schema)
            out[name] = tab
        return out

    pq_tables, csv_tables = arrow_tables(False), arrow_tables(True)

    def bare_parquet():
        d = fresh("bare.parquet")
        d.mkdir()
        for name, tab in pq_tables.items():
            pq.write_table(tab, d / f"{name}.parquet", row_group_size=ROW_GROUP_ROWS,
                           compression="snappy", use_dictionary=["phase", "status"],
                           write_statistics=True)

    def bare_parquet_durable():
        """The same files made durable as the exporter's output is when it returns (each
        file, its directory and the directory's parent fsynced)."""
        bare_parquet()
        d = workdir / "bare.parquet"
        for p in (*d.iterdir(), d, workdir):
            fd = os.open(p, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)

    def bare_csv():
        d = fresh("bare.csv")
        d.mkdir()
        opts = pacsv.WriteOptions(include_header=True, quoting_style="none")
        for name, tab in csv_tables.items():
            pacsv.write_csv(tab, d / f"{name}.csv", write_options=opts)

    def pandas_csv():
        d = fresh("pandas.csv")
        d.mkdir()
        pop.samples.to_csv(d / "samples.csv", index=False)
        pop.trials.to_csv(d / "trials.csv", index=False)

    def mcap_messages():
        """Yield (log time ns, FrameTransform, JointStates) per sample, the two messages
        mutated in place (the exporter's own pattern)."""
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.JointStates_pb2 import JointStates

        from dnapgen_mcap import DEFAULT_GAP

        s = pop.samples
        # the exporter's timeline (trials back to back, DEFAULT_GAP after each), so that
        # these are exactly the exporter's messages (checked by same_mcap_messages)
        t_ns = np.rint(s["t"].to_numpy() * 1e9).astype(np.int64)
        size = s.groupby("trial").size().to_numpy()
        last = t_ns[np.cumsum(size) - 1]
        gap_ns = int(round(DEFAULT_GAP * 1e9))
        start = np.concatenate([[0], np.cumsum(last + gap_ns)[:-1]]).astype(np.int64)
        ns = np.repeat(start, size) + t_ns
        half = 0.5 * s["theta"].to_numpy()
        tf = FrameTransform(parent_frame_id="world", child_frame_id="link")
        js = JointStates()
        el = js.joints.add(name="elbow")
        ph = js.joints.add(name="phase")
        for n_, z, c, th, om, ac, tq, p in zip(
                ns.tolist(), np.sin(half).tolist(), np.cos(half).tolist(),
                s["theta"].tolist(), s["omega"].tolist(), s["accel"].tolist(),
                s["torque"].tolist(), s["phase"].cat.codes.astype(float).tolist()):
            sec, nsec = divmod(n_, 1_000_000_000)
            tf.timestamp.seconds, tf.timestamp.nanos = sec, nsec
            tf.rotation.z, tf.rotation.w = z, c
            js.timestamp.seconds, js.timestamp.nanos = sec, nsec
            el.position, el.velocity, el.acceleration, el.effort = th, om, ac, tq
            ph.position = p
            yield n_, tf, js

    def bare_mcap():
        from mcap_protobuf.writer import Writer

        with open(fresh("bare.mcap"), "wb") as f:
            w = Writer(f)
            for n_, tf, js in mcap_messages():
                w.write_message("/tf", tf, n_, n_)
                w.write_message("/arm/joint_states", js, n_, n_)
            w.finish()

    prebuilt = []  # the serialised messages, built once and not timed (the baseline)

    def build_messages():
        for n_, tf, js in mcap_messages():
            prebuilt.append((n_, tf.SerializeToString(), js.SerializeToString()))

    def bare_mcap_prebuilt():
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
        from mcap.writer import CompressionType, Writer as McapWriter
        from mcap_protobuf.schema import register_schema

        if not prebuilt:
            build_messages()
        with open(fresh("prebuilt.mcap"), "wb") as f:
            w = McapWriter(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
            w.start(profile="", library="bench")
            a = w.register_channel("/tf", "protobuf", register_schema(w, FrameTransform))
            b = w.register_channel("/arm/joint_states", "protobuf", register_schema(w, JointStates))
            add = w.add_message
            for n_, tfb, jsb in prebuilt:
                add(a, n_, tfb, n_)
                add(b, n_, jsb, n_)
            w.finish()

    def same_parquet_files():
        """Untimed fairness check: the bare library wrote byte for byte the exporter's part
        files (same table, schema, compression, row groups, dictionary columns and page
        checksums), so both sides encode the same thing; only when the exporter wrote one
        partition (the default size), else there is no one-to-one file to compare."""
        exp = workdir / "exp.parquet"
        parts = json.loads((exp / "manifest.json").read_text())["dataset"]["partitions"]
        if len(parts) != 1:
            return {"byte_identical": None, "partitions": len(parts)}
        same = all((exp / rel).read_bytes() == (workdir / "bare.parquet" / f"{name}.parquet")
                   .read_bytes() for name, rel in parts[0]["files"].items())
        return {"byte_identical": same, "partitions": 1}

    def same_mcap_messages():
        """Untimed fairness check: the exporter's /tf and /arm/joint_states messages (the
        last exporter run's file) are byte for byte the pre-built ones, in the same order,
        and both files use the same chunk compression."""
        from mcap.reader import make_reader

        def read(path):
            got = {"/tf": [], "/arm/joint_states": []}
            with open(path, "rb") as f:
                r = make_reader(f)
                for _, ch, m in r.iter_messages(topics=list(got), log_time_order=False):
                    got[ch.topic].append((m.log_time, m.data))
                comp = {c.compression for c in r.get_summary().chunk_indexes}
            return got, comp

        got, comp = read(workdir / "exp.mcap")
        _, comp_bare = read(workdir / "prebuilt.mcap")
        want_tf = [(n_, a) for n_, a, _ in prebuilt]
        want_js = [(n_, b) for n_, _, b in prebuilt]
        same = got["/tf"] == want_tf and got["/arm/joint_states"] == want_js
        return {"messages": len(want_tf) + len(want_js), "byte_identical": same,
                "compression": sorted(comp), "same_compression": comp == comp_bare}

    def bare_bvh():
        s = pop.samples
        keep = grid_mask(s["trial"].to_numpy(), s["t"].to_numpy(), pop.manifest["rate"])
        m = np.zeros((int(keep.sum()), N_CHANNELS))
        m[:, ELBOW_CHANNEL] = np.degrees(s["theta"].to_numpy()[keep])
        np.savetxt(fresh("bare.bvh"), m, fmt="%.17g")

    for fn, out in ((bare_parquet, "bare.parquet"), (bare_parquet_durable, "bare.parquet"),
                    (bare_csv, "bare.csv"),
                    (pandas_csv, "pandas.csv"), (bare_mcap, "bare.mcap"),
                    (bare_mcap_prebuilt, "prebuilt.mcap"), (bare_bvh, "bare.bvh")):
        fn.out = out
    cases = [("parquet", ".parquet", bare_parquet, "pyarrow.parquet.write_table"),
             ("parquet", ".parquet", bare_parquet_durable,
              "pyarrow.parquet.write_table + fsync (durable)"),
             ("csv", "/", bare_csv, "pyarrow.csv.write_csv"),
             ("csv", "/", pandas_csv, "pandas.DataFrame.to_csv (for scale)"),
             ("bvh", ".bvh", bare_bvh, "numpy.savetxt (15 channels)"),
             ("mcap", ".mcap", bare_mcap, "mcap_protobuf Writer.write_message, 2 msgs/sample"),
             ("mcap", ".mcap", bare_mcap_prebuilt,
              "mcap Writer.add_message of pre-built messages, 2 msgs/sample")]
    cases = [c for c in cases if only is None or c[0] in only]
    if any(c[0] == "mcap" for c in cases):
        build_messages()
    for name, suffix, bare, bare_name in cases:
        slow = bare is pandas_csv
        rep = 1 if slow else repeat
        run = exporter(name, suffix if suffix != "/" else ".csvdir")
        if not slow:  # interleaved, best wall time of each side (plus CPU times)
            e_best, b_best, e_cpu, b_cpu = best_interleaved(run, bare, rep, before)
        else:
            e_best, e_med = best(run, rep, before)
            b_best, b_med = best(bare, rep, before)
        rows.append({"exporter": name, "samples": n, "exporter_samples_per_s": n / e_best,
                     "bare": bare_name, "bare_samples_per_s": n / b_best,
                     "ratio": b_best / e_best, "repeats": rep})
        if not slow:
            rows[-1]["ratio_cpu"] = b_cpu / e_cpu
        if bare is bare_mcap_prebuilt:
            rows[-1]["messages_per_sample"] = 2
            rows[-1]["check"] = same_mcap_messages()
        if name == "parquet":
            rows[-1]["same_files"] = same_parquet_files()
    gen_t, _ = best(lambda: dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.05)],
                                             trials=trials_per_task, seed=1), 1)
    rows.append({"exporter": "(generation only)", "samples": n,
                 "exporter_samples_per_s": n / gen_t, "bare": "", "bare_samples_per_s": math.nan,
                 "ratio": math.nan, "repeats": 1})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rss-trials", type=int, nargs="+", default=[20_000, 1_000_000])
    ap.add_argument("--throughput-trials", type=int, default=1000,
                    help="trials per task (2 tasks; default 1000: ~2 M samples, so that the "
                         "per-file costs of a dataset weigh as in real runs)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-rss", action="store_true")
    ap.add_argument("--exporters", nargs="+", default=None,
                    help="throughput of these exporters only (parquet csv bvh mcap)")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--workdir", default=None,
                    help="where the benchmark makes its own temporary directory (default: "
                         "the system's); only that directory is written and removed")
    args = ap.parse_args(argv)
    if args.workdir:
        Path(args.workdir).mkdir(parents=True, exist_ok=True)
    # every output, and every removal, stays inside a directory this run created
    workdir = Path(tempfile.mkdtemp(prefix="bench_export-", dir=args.workdir))
    result = {}
    try:
        if not args.skip_rss:
            result["rss"] = []
            for n in args.rss_trials:
                r = peak_rss(n, workdir)
                result["rss"].append(r)
                print(f"peak RSS {r['trials']:>7} trials ({r['samples']:,} samples, "
                      f"{r['partitions']} parts, {r['bytes'] / 1e9:.2f} GB): "
                      f"{r['peak_rss_mb']:.0f} MB in {r['wall_s']:.1f} s   [{r['command']}]",
                      flush=True)
            lo, hi = result["rss"][0], result["rss"][-1]
            ratio = hi["peak_rss_mb"] / lo["peak_rss_mb"]
            result["rss_ratio"] = ratio
            print(f"peak RSS ratio {hi['trials']} / {lo['trials']} trials: {ratio:.3f} "
                  f"({'within' if ratio <= 1.5 else 'NOT within'} 1.5x)", flush=True)
        if not args.skip_throughput:
            result["throughput"] = throughput(args.throughput_trials, workdir, args.repeat,
                                              args.exporters)
            print(f"\n{'exporter':<18} {'samples':>9} {'samples/s':>12}   {'bare library':<52}"
                  f"{'samples/s':>12} {'exp/bare speed':>15}")
            for r in result["throughput"]:
                print(f"{r['exporter']:<18} {r['samples']:>9,} {r['exporter_samples_per_s']:>12,.0f}   "
                      f"{r['bare']:<52}{r['bare_samples_per_s']:>12,.0f} {r['ratio']:>15.2f}")
            for r in result["throughput"]:
                if "same_files" in r:
                    c = r["same_files"]
                    same = ("n/a" if c["byte_identical"] is None
                            else "byte-identical" if c["byte_identical"] else "NOT identical")
                    print(f"\nparquet vs {r['bare']}: part files {same} "
                          f"({c['partitions']} partition(s))")
            for r in result["throughput"]:
                if "check" in r:
                    c, k = r["check"], r["messages_per_sample"]
                    print(f"\nmcap vs pre-built: {r['exporter_samples_per_s'] * k:,.0f} vs "
                          f"{r['bare_samples_per_s'] * k:,.0f} messages/s (/tf + "
                          f"/arm/joint_states), ratio {r['ratio']:.3f} (CPU time: "
                          f"{r['ratio_cpu']:.3f}); the {c['messages']:,} "
                          f"messages are {'' if c['byte_identical'] else 'NOT '}byte-identical, "
                          f"chunk compression {'/'.join(c['compression'])} "
                          f"{'on both sides' if c['same_compression'] else 'DIFFERS'}")
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print("\n" + json.dumps(result, indent=1, default=float))
    return result


if __name__ == "__main__":
    main()
