"""Local multi-process execution: one snapshot producer per physical layer, chains as consumers.

A scenario's user plane is sequential in time (traffic backlog, PF averages, scheme state), so the
parallelism of a run on one machine comes from (a) building the physical-layer snapshots in their own
process and (b) splitting the schemes of the scenarios that share that physical layer into chains
that run side by side. A snapshot (about 12 MB for the reference study; the link gains are computed
by each consumer for the links it lights) is built once and placed in a ring of shared-memory slots;
every consumer maps the slot read-only (no copy, no pickling of the arrays: pickle protocol 5 with
out-of-band buffers; only a small skeleton travels through a queue) and releases it when its chains are done
with the snapshot. The
slots are reused, so their pages are faulted in once per process, not once per snapshot.

Results are those of the in-process run: each scheme keeps its own state, every random draw comes
from (seed, snapshot, purpose), and a reference to a shared snapshot that outlives its step is an
error (the slot would be overwritten), checked when the slot is released.
"""

from __future__ import annotations

import gc
import io
import multiprocessing as mp
import os
import pickle
import queue
import signal
import sys
import threading
import time
import traceback
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import kernels
from .freed_memory import keep_freed_memory
from .rundir import RunDir
from .runner import (
    Progress,
    StoredChain,
    WarmupProgress,
    chain_units,
    physical_key,
    run_in_process,
    schemes_of,
    snapshot_series,
    step_chains,
)

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from .config import Config, Study
    from .snapshot import Scene, Snapshot

# A chain's work, for spreading chains over processes (split_units): per user-plane scheme 1 + UEs / UP_UE_SCALE
# (most of it, the interference and the frame, does not grow with the UEs), for the control-plane schemes
# together CP_WEIGHT (1 + UEs / CP_UE_SCALE). Fitted to the main job's chains (round robin 12.7 / 14.0 s at 100 /
# 300 UEs per cell, the control plane 2.4 / 3.4 s; docs/PERFORMANCE.md); results do not depend on them.
UP_UE_SCALE, CP_WEIGHT, CP_UE_SCALE = 2000.0, 0.2, 400.0
N_SLOTS = 3  # the producer may run two snapshots ahead of the slowest consumer
EXTRA_PROCS = 2  # chain processes beyond the worker count when a group has more user-plane chains than that
PRIORITY_AFTER, LIGHT_SHARE, LIGHT_NICE = 3, 0.7, 10  # see _lower_light_chains
DEAD_GRACE_S = 5.0  # a child seen dead without its "done" fails the group after this long
_ALIGN = 64
_POLL_S = 1.0  # children check every second that the parent still lives
# set when a run stops: every group's monitor (a thread when groups run at once) stops its children
STOP = threading.Event()


class ChildFailed(RuntimeError):
    """A producer or chain process of a group died or raised: ``process`` names it (and its scenarios),
    ``detail`` is its exit code or its traceback."""

    def __init__(self, process: str, what: str, detail: str = "", os_error: OSError | None = None):
        self.process, self.detail, self.os_error = process, detail, os_error  # os_error: what a file system said
        super().__init__(f"{process} {what}")


class _Pickler(pickle.Pickler):
    """Protocol 5, numpy buffers out of band, the scene by reference (every process has its own)."""

    def __init__(self, f, scene: Scene, buffers: list):
        super().__init__(f, protocol=5, buffer_callback=buffers.append)
        self._scene = scene

    def persistent_id(self, obj):
        return "scene" if obj is self._scene else None


class _Unpickler(pickle.Unpickler):
    def __init__(self, f, scene: Scene, buffers):
        super().__init__(f, buffers=buffers)
        self._scene = scene

    def persistent_load(self, pid):
        if pid != "scene":
            raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")
        return self._scene


def write_slot(snap: Snapshot, scene: Scene, shm, name: str | None = None):
    """Put a snapshot's arrays into shared memory ``shm`` (a new, larger one, named ``name`` when given, when it
    does not fit: the caller unlinks the old one). Returns (shm, skeleton bytes, [(offset, nbytes)] of the
    buffers)."""
    from multiprocessing import shared_memory

    buffers: list = []
    f = io.BytesIO()
    _Pickler(f, scene, buffers).dump(snap)
    raws = [b.raw() for b in buffers]
    spans, off = [], 0
    for r in raws:
        spans.append((off, r.nbytes))
        off += -(-r.nbytes // _ALIGN) * _ALIGN
    if shm is None or shm.size < off:
        shm = shared_memory.SharedMemory(name=name, create=True, size=max(_ALIGN, int(off * 1.25)))
    buf = shm.buf
    for (o, nb), r in zip(spans, raws):
        buf[o:o + nb] = r
    del buf, raws, buffers
    return shm, f.getvalue(), spans


def read_slot(shm, skeleton: bytes, spans, scene: Scene):
    """The snapshot in ``shm``, its arrays read-only views of the shared memory (no copy), with
    ``scene`` as its scene. Returns (snapshot, views); pass the views to release_views when done."""
    ro = shm.buf.toreadonly()
    # byte arrays as the out-of-band buffers: every array unpickled from one keeps a reference to it
    # (through its base's buffer), which release_views counts
    views = [np.frombuffer(ro, dtype=np.uint8, count=nb, offset=o) for o, nb in spans]
    return _Unpickler(io.BytesIO(skeleton), scene, views).load(), views + [ro]


def release_views(views, what: str) -> None:
    """Release the views of a slot; a reference into it still alive (a state or record that kept an
    array of the snapshot instead of a copy) is an error, since the slot is about to be overwritten.
    numpy arrays made from a buffer keep the view object as their base, so a view referenced from
    anywhere but ``views`` means such an array is still alive."""
    if _held(views):
        gc.collect()  # a reference cycle may hold the last reference
        if _held(views):
            raise RuntimeError(f"a reference into shared snapshot {what} outlived its step; "
                               "copy what a scheme state or record keeps of a snapshot")
    for v in views:
        if isinstance(v, memoryview):
            v.release()


def _held(views) -> bool:
    # references to each view: the list, the loop variable, getrefcount's argument
    return any(sys.getrefcount(v) > 3 for v in views if not isinstance(v, memoryview))


def _cpu() -> dict:
    """This process's CPU time so far (user and system, seconds), imports included."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return {"cpu_user_s": r.ru_utime, "cpu_sys_s": r.ru_stime, "minor_faults": r.ru_minflt}


def _get(q, parent=None):
    """Blocking get that gives up when the parent process has died (a killed run leaves no orphans)."""
    parent = parent or mp.parent_process()
    while True:
        try:
            return q.get(timeout=_POLL_S)
        except queue.Empty:
            if parent is not None and not parent.is_alive():
                sys.exit(1)


def child_signals() -> None:
    """A child stops at once on SIGTERM (the parent's terminate) and leaves SIGINT (a terminal's Ctrl-C,
    sent to the whole process group) to the parent, which stops the children: no tracebacks from them."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # a closed terminal: the parent stops the children


def _fail(status, who, exc: BaseException) -> None:
    """End a child on the exception being handled: its traceback (and the OSError itself, for the line to name
    its path) to the parent, which stops the group, prints one line and keeps the traceback in run.log; then
    exit code 1 at once, without a traceback on the terminal and without the finalizers of shared memory still
    mapped by the snapshot's arrays."""
    # the OSError as its fields: an OSError subclass of a library need not unpickle, and a message the queue
    # cannot pickle would be lost
    os_error = (exc.errno, exc.strerror, exc.filename) if isinstance(exc, OSError) else None
    status.put(("error", who, (traceback.format_exc(), os_error)))
    status.close()
    status.join_thread()  # the message is in the pipe before the process goes
    os._exit(1)


def _producer(cfg: Config, n, feeds, releases, control, status, n_slots, prefix=None):

    child_signals()
    try:
        keep_freed_memory()
        t0 = time.perf_counter()
        series = snapshot_series(cfg, n)
        scene = series.scene
        timings = {"setup_s": time.perf_counter() - t0, "snapshot_s": 0.0, "copy_s": 0.0, "wait_s": 0.0}
        k0 = _get(control)
        slots: list = [None] * n_slots
        pending = [0] * n_slots  # consumers still holding each slot
        n_cons = len(feeds)
        for k in range(k0, n):
            i = (k - k0) % n_slots
            t = time.perf_counter()
            while pending[i]:
                pending[(_get(releases) - k0) % n_slots] -= 1
            timings["wait_s"] += time.perf_counter() - t
            t = time.perf_counter()
            snap = series.build(k)
            t1 = time.perf_counter()
            old = slots[i]
            slots[i], skeleton, spans = write_slot(snap, scene, old, None if prefix is None else f"{prefix}{k}")
            del snap
            if old is not None and old is not slots[i]:  # released by every consumer; they re-attach by name
                old.close()
                old.unlink()
            if slots[i] is not old:
                timings["slots_created"] = timings.get("slots_created", 0) + 1
                status.put(("slot", "producer", slots[i].name))  # the parent unlinks it if the group fails
            msg = (k, i, slots[i].name, skeleton, spans)
            for q in feeds:
                q.put(msg)
            pending[i] = n_cons
            timings["snapshot_s"] += t1 - t
            timings["copy_s"] += time.perf_counter() - t1
        for q in feeds:
            q.put(None)  # the end (also when there was nothing to do: every chain complete on resume)
        for i in range(n_slots):
            while pending[i]:
                pending[(_get(releases) - k0) % n_slots] -= 1
        for s in slots:
            if s is not None:
                s.close()
                s.unlink()
        timings["total_s"] = time.perf_counter() - t0
        status.put(("done", "producer", dict(timings, **_cpu())))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which stops the group
        if isinstance(exc, SystemExit):
            raise
        _fail(status, "producer", exc)


def _consumer(cid, units, n, out_dir, resume, checkpoint_every, feed, releases, status):
    from multiprocessing import shared_memory


    child_signals()
    try:
        keep_freed_memory()
        chains = [StoredChain(cfg, up, cp, n, out_dir, resume, checkpoint_every) for cfg, up, cp in units]
        if any(c.up for c in chains):  # the default chain's compiled loops, each process from another one
            kernels.warm_up(first=cid)
        k_first = min(c.start for c in chains)
        chains[0].on_warmup = lambda j, total: status.put(("warmup", cid, (j, total)))  # the parent's line
        status.put(("start", cid, k_first))
        attached: dict = {}  # slot -> SharedMemory, kept open so its pages stay mapped
        wait_s = 0.0
        while True:  # from the earliest start of the group's consumers to the producer's end mark
            t = time.perf_counter()
            msg = _get(feed)
            wait_s += time.perf_counter() - t
            if msg is None:
                break
            k, i, name, skeleton, spans = msg
            if i not in attached or attached[i].name != name:
                if i in attached:
                    attached[i].close()
                attached[i] = shared_memory.SharedMemory(name=name)
            snap, views = read_slot(attached[i], skeleton, spans, chains[0].scene)
            step_chains(chains, k, snap)
            del snap
            release_views(views, f"{k} (chains {', '.join(c.name for c in chains)})")
            del views
            releases.put(k)
            status.put(("step", cid, (k, time.process_time() if k >= k_first else None)))
        for s in attached.values():
            s.close()
        results = [c.result() for c in chains]
        for r in results:
            r["timings"].update(wait_s=wait_s, process=cid, **_cpu())  # CPU of the whole process
        status.put(("done", cid, results))
    except BaseException as exc:  # noqa: BLE001
        if isinstance(exc, SystemExit):
            raise
        _fail(status, cid, exc)


def chain_weight(n_user_plane: int, control_plane: bool, ue_per_cell: float) -> float:
    """The relative work of a chain with n_user_plane user-plane schemes (and the control-plane schemes if
    control_plane) at ue_per_cell UEs per cell (UP_UE_SCALE, CP_WEIGHT, CP_UE_SCALE)."""
    return (n_user_plane * (1.0 + ue_per_cell / UP_UE_SCALE)
            + (CP_WEIGHT * (1.0 + ue_per_cell / CP_UE_SCALE) if control_plane else 0.0))


def split_units(study: Study, members: list, scheme_names: list, n_procs: int) -> list[list]:
    """The chains of a group (runner.chain_units of each scenario), as (scenario config, user-plane schemes,
    control-plane schemes), spread over at most ``n_procs`` consumer processes; when there are more chains
    than processes, largest first (chain_weight) onto the least loaded process."""

    units = []
    for s in members:
        cfg = study.scenario(s)
        ue = float(cfg.traffic.ue_per_cell)
        units += [(chain_weight(len(up), bool(cp), ue), (cfg, up, cp))
                  for up, cp in chain_units(cfg, schemes_of(scheme_names, s))]
    n_procs = max(1, min(n_procs, len(units)))
    procs: list = [[0.0, []] for _ in range(n_procs)]
    for w, u in sorted(units, key=lambda x: -x[0]):
        p = min(procs, key=lambda x: x[0])
        p[0] += w
        p[1].append(u)
    return [p[1] for p in procs if p[1]]


def _lower_light_chains(children, cpu: dict) -> bool:
    """The run lasts as long as its costliest chain process (the critical path; the others wait for it
    through the ring), so once the processes' CPU per snapshot is measured, those that need less than
    LIGHT_SHARE of the costliest get a lower scheduling priority (nice +LIGHT_NICE): they then run on
    the time the critical one leaves, instead of taking turns with it. The producer keeps its priority
    (everyone waits for it); results do not depend on scheduling."""
    if not hasattr(os, "setpriority"):
        return True
    rate = {c: (v[-1] - v[0]) / (len(v) - 1) for c, v in cpu.items()}
    top = max(rate.values())
    for c, r in rate.items():
        if r < LIGHT_SHARE * top:
            try:
                os.setpriority(os.PRIO_PROCESS, children[c].pid, LIGHT_NICE)
            except OSError:
                pass
    return True


def run_group(study: Study, members, scheme_names, n, out_dir, resume, checkpoint_every, quiet, n_procs,
              start_method: str = "fork") -> list:
    """One physical-layer group: a producer and its consumer processes. Returns the chains' results
    (plus the producer's timings under the chain name "<scenarios>/snapshots"). A failing or killed
    child stops the whole group with a RuntimeError naming it."""
    procs_units = split_units(study, members, scheme_names, n_procs)
    # fork where there is one: the children start with this process's imports instead of redoing them
    ctx = mp.get_context(start_method if start_method in mp.get_all_start_methods() else "spawn")
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()  # one tracker for the group: it unlinks the slots if all of it dies
    # the producer names its slots PREFIX<k>: a slot created just before a stop, whose "slot" message never left
    # the producer, is found by its name and unlinked too (else the tracker warns of a leak at exit)
    prefix = f"{RunDir(out_dir).slot_prefix}{uuid.uuid4().hex[:6]}_"  # the next run into out_dir removes leftovers
    status, releases, control = ctx.Queue(), ctx.Queue(), ctx.Queue()
    feeds = [ctx.Queue() for _ in procs_units]
    children = {"producer": ctx.Process(target=_producer, name="lmcsn-snapshots", daemon=True,
                                        args=(study.scenario(members[0]), n, feeds, releases, control, status,
                                              N_SLOTS, prefix))}
    for cid, units in enumerate(procs_units):
        children[cid] = ctx.Process(target=_consumer, name=f"lmcsn-chains-{cid}", daemon=True,
                                    args=(cid, units, n, out_dir, resume, checkpoint_every, feeds[cid], releases,
                                          status))
    for p in children.values():
        p.start()
    starts, done_k, results, prod = {}, {}, [], None
    cpu: dict = {}  # consumer -> its CPU time after each snapshot
    reniced = False
    dead_since: dict = {}
    slot_names: set = set()
    prog = None
    finished: set = set()
    warm = None  # (the consumer whose warm-up the line follows, its WarmupProgress or None when quiet)
    try:
        while len(finished) < len(children):
            if STOP.is_set():  # another group's monitor (or the main thread) is stopping the run
                raise RuntimeError("stopped")
            try:
                kind, who, payload = status.get(timeout=0.5)
            except queue.Empty:
                now = time.monotonic()
                for who_, p in children.items():
                    if who_ not in finished and not p.is_alive():
                        # its last messages may still be in the queue: decide only after a grace period
                        if now - dead_since.setdefault(who_, now) > DEAD_GRACE_S:
                            raise ChildFailed(f"{p.name} ({','.join(members)})", f"exited with code {p.exitcode}"
                                              + (f" (killed by {signal.Signals(-p.exitcode).name})"
                                                 if p.exitcode is not None and p.exitcode < 0 else ""))
                continue
            if kind == "error":
                tb, os_error = payload
                last = (tb.strip().splitlines() or ["?"])[-1]
                raise ChildFailed(f"{children[who].name} ({','.join(members)})", f"failed: {last}", tb,
                                  None if os_error is None else OSError(*os_error))
            if kind == "slot":
                slot_names.add(payload)
            elif kind == "start":
                starts[who] = payload
                if len(starts) == len(procs_units):
                    k0 = min(starts.values())
                    control.put(k0)
                    prog = Progress(n - k0, ",".join(members), quiet)
                    done_k = {c: k0 - 1 for c in starts}
            elif kind == "warmup":
                if warm is None:
                    warm = (who, None if quiet else WarmupProgress(",".join(members)))
                if warm[0] == who and warm[1] is not None:  # one consumer's: each runs the same warm-up
                    warm[1](*payload)
            elif kind == "step":
                before = min(done_k.values())
                k_done, cpu_s = payload
                done_k[who] = k_done
                if min(done_k.values()) > before:
                    prog.step(min(done_k.values()) - before)
                if cpu_s is not None:  # None: a snapshot before the process's chains start (resume)
                    cpu.setdefault(who, []).append(cpu_s)
                if not reniced and len(cpu) == len(procs_units) and all(len(v) > PRIORITY_AFTER for v in cpu.values()):
                    reniced = _lower_light_chains(children, cpu)
            elif kind == "done":
                finished.add(who)
                if who == "producer":
                    prod = payload
                else:
                    results += payload
        for p in children.values():
            p.join()
    finally:
        for p in children.values():
            if p.is_alive():
                p.terminate()
                p.join()
        while True:  # slots announced after the last message read (a stop mid-snapshot): unlink those too
            try:
                kind, _, payload = status.get(timeout=0.05)
            except (queue.Empty, OSError, EOFError, ValueError):
                break
            if kind == "slot":
                slot_names.add(payload)
        # left by a failed or terminated producer (a finished one unlinked them)
        _unlink(slot_names | named_slots(prefix))
    results.append({"scenario": members[0], "chain": ",".join(members) + "/snapshots", "start": min(starts.values()),
                    "recomputed": [], "timings": prod})
    return results


def named_slots(prefix: str) -> set:
    """Names of the shared-memory segments that start with ``prefix`` (POSIX shared memory lives in /dev/shm
    on Linux; elsewhere none are found and the slots the parent heard of are all it unlinks)."""
    shm_dir = Path("/dev/shm")
    return {f.name for f in shm_dir.glob(prefix + "*")} if shm_dir.is_dir() else set()


def _unlink(names) -> None:
    from multiprocessing import shared_memory

    for name in names:
        try:
            shm = shared_memory.SharedMemory(name=name)
        except (FileNotFoundError, OSError):
            continue
        shm.close()
        shm.unlink()


def group_processes(study: Study, groups, scheme_names, workers: int) -> tuple[int, int]:
    """(groups run at once, chain processes per group) of run_groups (and of memcheck's estimate): as many
    groups at a time as ``workers`` can keep busy, each with an equal share of the workers; EXTRA_PROCS more
    processes when a group has more user-plane chains than its share, so that a light chain never waits behind
    a heavy one (the light ones are lowered in priority, _lower_light_chains); else one process per worker,
    the control-plane chains beside the user-plane ones (fewer processes to set up: the main job's four chains
    in two processes, 2 CPU-s less than in four)."""
    n_chains = max(sum(len(chain_units(study.scenario(s), schemes_of(scheme_names, s))) for s in g) for g in groups)
    at_once = min(len(groups), max(1, workers // n_chains))
    share = max(1, workers // at_once)
    n_up = max(sum(len(schemes_of(scheme_names, s)) for s in g) for g in groups)
    return at_once, share + (EXTRA_PROCS if n_up > share else 0)


def run_groups(study: Study, groups, scheme_names, n_snapshots, out_dir, resume, checkpoint_every, quiet,
               workers) -> list:
    """The physical-layer groups of a run: as many at a time as ``workers`` can keep busy (each gets an
    equal share of the workers, plus EXTRA_PROCS chain processes when it has more user-plane chains than its
    share), the rest one after another."""
    at_once, procs = group_processes(study, groups, scheme_names, workers)
    args = [(study, g, scheme_names, n_snapshots[g[0]], out_dir, resume, checkpoint_every, quiet, procs)
            for g in groups]
    if at_once == 1:
        return [r for a in args for r in run_group(*a)]
    # several groups at once: their monitors are threads of this process, which must not fork
    from concurrent.futures import ThreadPoolExecutor

    STOP.clear()
    with ThreadPoolExecutor(at_once) as ex:
        futures = [ex.submit(run_group, *a, "spawn") for a in args]
        try:
            return [r for f in futures for r in f.result()]
        except BaseException:  # a failed group or a signal (raised in this thread): stop the other groups too
            STOP.set()
            for f in futures:
                f.cancel()
            raise


def run_local(study: Study, scenarios: list, scheme_names: list, n_snapshots: dict, out_dir: str,
              resume: bool = False, checkpoint_every: int = 10, quiet: bool = False, workers: int = 1) -> list:
    """Simulate the scenarios into the run store on this machine. Scenarios are grouped by physical
    layer (physical_key): each snapshot of a group is built once and shared by all its scenarios and
    schemes. With one worker everything runs in this process; with more, each group runs as one
    producer process (builds the snapshots into shared memory) and up to ``workers`` consumer processes
    (run_group). Returns one result dict per chain."""
    keep_freed_memory()
    groups: dict = {}
    for s in scenarios:
        groups.setdefault((physical_key(study.scenario(s)), n_snapshots[s]), []).append(s)
    if workers > 1:
        return run_groups(study, list(groups.values()), scheme_names, n_snapshots, out_dir, resume,
                          checkpoint_every, quiet, workers)
    done = []
    for members in groups.values():
        n = n_snapshots[members[0]]
        chains = [StoredChain(study.scenario(s), schemes_of(scheme_names, s),
                              list(study.scenario(s).schemes.control_plane), n, out_dir, resume, checkpoint_every)
                  for s in members]
        done += run_in_process(chains, n, ",".join(members), quiet)
    return done
