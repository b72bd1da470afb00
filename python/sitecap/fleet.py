"""`sitecap fleet`: replay and score a store's sessions on a Ray cluster (docs/fleet.md).

    sitecap fleet replay  --archive URI --select QUERY --pipeline P.toml [--address auto|ray://...]
    sitecap fleet metrics --archive URI --select QUERY --pipeline P.toml --out DIR
    sitecap fleet compare --archive URI --select QUERY --a A.toml --b B.toml --out DIR

Every task runs the sitecap binary on one session, so a run file is the one `sitecap replay`
writes on one machine, byte for byte. The driver asks the store's catalog once what is
there: sessions that already have a run of the pipeline are not submitted again (a rerun
after a crash does only the missing work). A session whose task fails for good (a corrupt
file) is reported with its id and error while the rest complete, and the job exits 1 naming
it. A task that finds the store unreachable retries with backoff; a worker that dies is
retried by Ray (`--retries`).

`metrics` scores each session's run into a state file on a worker (`sitecap metrics
--state-out`); the driver merges the states in session-id order (`sitecap metrics
--states`), so the tables are those of `sitecap metrics` over the same runs in that order,
whatever order the tasks finished in. `compare` resolves both sides' runs the same way and
compares them on the driver with `sitecap compare` (sides keyed by session id, the seed
fixed), so its bootstrap never depends on scheduling.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ._bin import environment, find_sitecap

# What an unreachable store says through object_store / reqwest: worth another try.
TRANSIENT = (
    "error sending request",
    "connection refused",
    "connection reset",
    "connection closed",
    "timed out",
    "broken pipe",
    "dns error",
    "unreachable",
)


class SessionFailed(Exception):
    """A session that failed for good: its id and sitecap's message."""

    def __init__(self, session: str, message: str):
        super().__init__(f"session {session}: {message}")
        self.session = session
        self.message = message

    def __reduce__(self):
        return (SessionFailed, (self.session, self.message))


def transient(stderr: str) -> bool:
    low = stderr.lower()
    return any(t in low for t in TRANSIENT)


def sitecap(args: list, env: dict, tries: int = 1, backoff: float = 0.5) -> str:
    """Runs sitecap, its stdout; a failure that says the store could not be reached is
    retried `tries` times in all, waiting backoff, 2·backoff, 4·backoff ... between."""
    for attempt in range(tries):
        p = subprocess.run(
            [find_sitecap(), *map(str, args)], capture_output=True, text=True, env=env
        )
        if p.returncode == 0:
            return p.stdout
        if attempt + 1 < tries and transient(p.stderr):
            time.sleep(backoff * 2**attempt)
            continue
        raise RuntimeError(p.stderr.strip() or f"sitecap exited {p.returncode}")
    raise AssertionError("unreachable")


def object_uri(store: str, kind: str, sha: str) -> str:
    """The input argument naming a stored object (archive::input's forms)."""
    if store.startswith(("s3://", "file://")):
        return f"{store.rstrip('/')}/{kind}/{sha}.mcap"
    return str(Path(store) / kind / f"{sha}.mcap")


def sha256_text(text: bytes) -> str:
    return hashlib.sha256(text).hexdigest()


def forwarded_env() -> dict:
    """The driver's variables a worker needs (the store's credentials, sitecap's and ONNX
    Runtime's settings), less the per-process catalog and cache."""
    own = ("SITECAP_CATALOG", "SITECAP_CACHE_DIR")
    keep = ("AWS_", "SITECAP_", "ORT_")
    return {k: v for k, v in os.environ.items() if k.startswith(keep) and k not in own}


def worker_env(opts: dict) -> dict:
    """This worker process's environment: its own catalog and cache (SQLite files are not
    shared between processes), and the wheel's ONNX Runtime."""
    base = Path(tempfile.gettempdir()) / f"sitecap-fleet-{os.getpid()}"
    env = environment(dict(os.environ, **opts.get("env", {})))
    for k in ("SITECAP_CATALOG", "SITECAP_CACHE_DIR"):
        env.pop(k, None)
    # Ray gives a task one CPU; more replay threads would only contend with the others.
    env.setdefault("RAYON_NUM_THREADS", "1")
    env.setdefault("SITECAP_CATALOG", str(base / "catalog.sqlite"))
    env.setdefault("SITECAP_CACHE_DIR", str(base / "cache"))
    return env


def kill_once(session: str, opts: dict) -> None:
    """Fault injection for the tests (SITECAP_FLEET_KILL_ONCE=DIR): a task whose session
    has a file DIR/<session>.kill removes it and kills its own worker process, as a machine
    lost mid-task would; Ray's retry finds no file and does the work."""
    d = opts.get("env", {}).get("SITECAP_FLEET_KILL_ONCE")
    if not d:
        return
    try:
        os.rename(Path(d) / f"{session}.kill", Path(d) / f"{session}.killed")
    except FileNotFoundError:
        return
    os.kill(os.getpid(), signal.SIGKILL)


class Worker:
    """This Ray worker process's long-lived `sitecap fleet-worker` (fleet/src/lib.rs): one
    job a line on its stdin, its answer a line on its stdout. Started by the first task the
    process runs and kept for the next, so a task pays neither a process start nor a model
    load (the detector's sessions stay loaded). It reads EOF and ends when this process
    dies."""

    def __init__(self, env: dict):
        self.env = env
        # Its stderr (what it fetched and pushed) goes to a log of this process, not to
        # the driver's terminal; a job's error comes back in its answer.
        base = Path(tempfile.gettempdir()) / f"sitecap-fleet-{os.getpid()}"
        base.mkdir(parents=True, exist_ok=True)
        with open(base / "fleet-worker.log", "ab") as log:
            self.proc = subprocess.Popen(
                [find_sitecap(), "fleet-worker"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                stderr=log, text=True, env=env, bufsize=1,
            )

    def ask(self, job: dict) -> dict:
        try:
            self.proc.stdin.write(json.dumps(job) + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        except (BrokenPipeError, OSError):
            line = ""
        if not line:
            code = self.proc.wait()
            raise RuntimeError(f"the sitecap fleet-worker process ended (exit status {code})")
        return json.loads(line)


_WORKERS: dict = {}


def worker(env: dict) -> Worker:
    """This process's worker for `env` (a new one if the last has ended)."""
    key = tuple(sorted(env.items()))
    w = _WORKERS.get(key)
    if w is None or w.proc.poll() is not None:
        w = _WORKERS[key] = Worker(env)
    return w


def ask(job: dict, env: dict, tries: int, backoff: float) -> dict:
    """Runs one job on this process's worker; an answer that says the store could not be
    reached is retried `tries` times in all, with backoff as `sitecap`."""
    for attempt in range(tries):
        try:
            answer = worker(env).ask(job)
        except RuntimeError:
            _WORKERS.clear()  # a crashed worker: the next job gets a fresh one
            raise
        if answer.get("ok"):
            return answer
        if attempt + 1 < tries and transient(answer["error"]):
            time.sleep(backoff * 2**attempt)
            continue
        raise RuntimeError(answer["error"])
    raise AssertionError("unreachable")


def pipeline_file(pipeline: bytes) -> Path:
    """The pipeline's text in a file of this worker process, written once (named by its
    sha256, so the same text is the same file)."""
    base = Path(tempfile.gettempdir()) / f"sitecap-fleet-{os.getpid()}" / "pipelines"
    f = base / f"{sha256_text(pipeline)}.toml"
    if not f.is_file():
        base.mkdir(parents=True, exist_ok=True)
        tmp = f.with_suffix(".partial")
        tmp.write_bytes(pipeline)
        tmp.rename(f)
    return f


def replay_task(store: str, session: str, pipeline: bytes, models: str, opts: dict) -> dict:
    """Replays one session from the store and pushes its run there, on this process's
    long-lived sitecap (the run file is the one `sitecap replay` writes)."""
    env = worker_env(opts)
    kill_once(session, opts)
    start = time.monotonic()
    out = Path(tempfile.gettempdir()) / f"sitecap-fleet-{os.getpid()}" / "runs"
    job = {"session": object_uri(store, "sessions", session), "pipeline": str(pipeline_file(pipeline)),
           "models": models, "out": str(out), "archive": store}
    try:
        a = ask(job, env, opts["tries"], opts["backoff"])
    except (RuntimeError, ValueError) as e:
        raise SessionFailed(session, str(e)) from None
    Path(a["run"]).unlink(missing_ok=True)  # it is in the store now
    return {
        "session": session,
        "run_id": a["run_id"],
        "seconds": time.monotonic() - start,
        "replay_seconds": a["seconds"],
        "fetch_seconds": a["fetch_seconds"],
        "push_seconds": a["push_seconds"],
    }


def score_task(store: str, session: str, run_sha: str, gt_sha: str, opts: dict) -> bytes:
    """Scores one session's run against its annotation layer into a state (its bytes)."""
    env = worker_env(opts)
    work = Path(tempfile.mkdtemp(prefix="sitecap-task-"))
    try:
        run = object_uri(store, "runs", run_sha)
        gt = object_uri(store, "annotations", gt_sha)
        state = work / "state"
        args = ["metrics", "--run", run, "--gt", gt, "--state-out", state]
        sitecap(args, env, opts["tries"], opts["backoff"])
        return state.read_bytes()
    except (RuntimeError, OSError) as e:
        raise SessionFailed(session, str(e)) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)


class Catalog:
    """The driver's questions to the store's catalog (one `sitecap archive` call each)."""

    def __init__(self, store: str, env: dict, tries: int, backoff: float):
        self.store, self.env, self.tries, self.backoff = store, env, tries, backoff

    def query(self, *args) -> list:
        out = sitecap(["archive", *args, "--archive", self.store, "--json"], self.env, self.tries, self.backoff)
        return json.loads(out)

    def sessions(self, select: str) -> list[str]:
        return sorted(r["id"] for r in self.query("ls", *shlex.split(select)))

    def runs_of(self, pipeline_sha: str) -> dict[str, str]:
        """Session id -> the run file's sha256 of the pipeline (the smallest, if several)."""
        found = {}
        for r in sorted(self.query("find", "--pipeline", pipeline_sha), key=lambda r: r["sha256"]):
            found.setdefault(r["session_id"], r["sha256"])
        return found

    def annotations_of(self, session: str) -> str:
        rows = sorted(r["sha256"] for r in self.query("find", "--offline", "--annotations", session))
        if not rows:
            raise SessionFailed(session, "has no annotation layer in the store")
        return rows[0]


class Progress:
    """The driver's progress line on stderr: done, failed, running, queued."""

    def __init__(self, what: str, total: int, slots: int):
        self.what, self.total, self.slots = what, total, slots
        self.done = self.failed = 0
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def show(self, pending: int, final: bool = False) -> None:
        running = min(pending, self.slots)
        line = (
            f"fleet {self.what}: {self.done}/{self.total} done, {self.failed} failed, "
            f"{running} running, {pending - running} queued"
        )
        if self.tty:
            print("\r" + line, end="\n" if final else "", file=sys.stderr, flush=True)
        elif final or time.monotonic() - self.last > 5:
            print(line, file=sys.stderr, flush=True)
            self.last = time.monotonic()


def gather(ray, refs: dict, progress: Progress) -> tuple[dict, dict]:
    """Waits for every task: results and errors by session id."""
    results, errors = {}, {}
    by_ref = {ref: session for session, ref in refs.items()}
    pending = list(by_ref)
    progress.show(len(pending))
    while pending:
        ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
        for ref in ready:
            session = by_ref[ref]
            try:
                results[session] = ray.get(ref)
                progress.done += 1
            except Exception as e:  # a task's own error, or one Ray gave up retrying
                cause = getattr(e, "cause", None) or e
                errors[session] = getattr(cause, "message", None) or str(cause).strip()
                progress.failed += 1
        progress.show(len(pending))
    progress.show(0, final=True)
    return results, errors


def connect(args) -> object:
    import ray  # noqa: PLC0415 (an optional dependency: the `fleet` extra)

    runtime_env = {"env_vars": forwarded_env()}
    if args.wheel:
        runtime_env["pip"] = [str(Path(args.wheel).resolve())]
    kw = {"address": args.address} if args.address else {"num_cpus": args.workers}
    ray.init(runtime_env=runtime_env, include_dashboard=False, logging_level="ERROR", **kw)
    return ray


def report_failures(errors: dict) -> int:
    for session in sorted(errors):
        print(f"failed: session {session}: {errors[session]}", file=sys.stderr)
    if errors:
        print(f"fleet: {len(errors)} session(s) failed: {', '.join(sorted(errors))}", file=sys.stderr)
    return 1 if errors else 0


def cmd_replay(args, ray, cat: Catalog, opts: dict) -> int:
    pipeline = Path(args.pipeline).read_bytes()
    sessions = cat.sessions(args.select)
    have = cat.runs_of(sha256_text(pipeline))
    todo = [s for s in sessions if s not in have]
    task = ray.remote(max_retries=args.retries)(replay_task)
    models = str(Path(args.models).resolve())
    start = time.monotonic()
    refs = {s: task.remote(args.archive, s, pipeline, models, opts) for s in todo}
    progress = Progress("replay", len(todo), int(ray.cluster_resources().get("CPU", 1)))
    results, errors = gather(ray, refs, progress)
    summary = {
        "sessions": len(sessions),
        "skipped": len(sessions) - len(todo),
        "replayed": len(results),
        "failed": sorted(errors),
        "runs": {s: r["run_id"] for s, r in sorted(results.items())},
        "job_seconds": round(time.monotonic() - start, 6),
        "task_seconds": round(sum(r["seconds"] for r in results.values()), 6),
        "replay_seconds": round(sum(r["replay_seconds"] for r in results.values()), 6),
        "fetch_seconds": round(sum(r["fetch_seconds"] for r in results.values()), 6),
        "push_seconds": round(sum(r["push_seconds"] for r in results.values()), 6),
    }
    print(json.dumps(summary, indent=2) if args.json else
          f"{summary['replayed']} replayed, {summary['skipped']} already in the store, "
          f"{len(errors)} failed, of {len(sessions)} sessions")
    return report_failures(errors)


def scored_states(args, ray, cat: Catalog, opts: dict, pipeline: bytes, work: Path):
    """Scores every selected session's run of `pipeline` on the cluster: state files in
    session-id order, and the errors."""
    sessions = cat.sessions(args.select)
    runs = cat.runs_of(sha256_text(pipeline))
    errors = {s: "has no run of the pipeline in the store (run `fleet replay` first)"
              for s in sessions if s not in runs}
    task = ray.remote(max_retries=args.retries)(score_task)
    refs = {}
    for s in (s for s in sessions if s in runs):
        try:
            refs[s] = task.remote(args.archive, s, runs[s], cat.annotations_of(s), opts)
        except SessionFailed as e:
            errors[s] = e.message
    progress = Progress("metrics", len(refs), int(ray.cluster_resources().get("CPU", 1)))
    results, failed = gather(ray, refs, progress)
    errors.update(failed)
    files = []
    for s in sorted(results):
        f = work / f"{s}.state"
        f.write_bytes(results[s])
        files.append(f)
    return files, errors


def cmd_metrics(args, ray, cat: Catalog, opts: dict) -> int:
    work = Path(tempfile.mkdtemp(prefix="sitecap-fleet-"))
    try:
        pipeline = Path(args.pipeline).read_bytes()
        files, errors = scored_states(args, ray, cat, opts, pipeline, work)
        if errors:
            return report_failures(errors)
        extra = sign_args(args)
        out = sitecap(["metrics", "--states", *files, "--out", args.out, *extra], cat.env)
        print(out, end="")
        return 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


def cmd_compare(args, ray, cat: Catalog, opts: dict) -> int:
    sessions = cat.sessions(args.select)
    sides = {}
    errors = {}
    for name, p in (("A", args.a), ("B", args.b)):
        runs = cat.runs_of(sha256_text(Path(p).read_bytes()))
        for s in sessions:
            if s not in runs:
                errors[s] = f"has no run of side {name}'s pipeline {p} in the store"
        sides[name] = [object_uri(args.archive, "runs", runs[s]) for s in sessions if s in runs]
    if errors:
        return report_failures(errors)
    gts = [object_uri(args.archive, "annotations", cat.annotations_of(s)) for s in sessions]
    cmd = ["compare", "--a", *sides["A"], "--b", *sides["B"], "--gt", *gts, "--out", args.out]
    cmd += ["--resamples", args.resamples, "--seed", args.seed, *sign_args(args)]
    print(sitecap(cmd, cat.env, cat.tries, cat.backoff), end="")
    return 0


def sign_args(args) -> list:
    extra = ["--sign-key", args.sign_key] if args.sign_key else []
    return extra + (["--archive", args.archive] if args.push else [])


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitecap fleet", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--archive", required=True, help="the store (a directory or s3://BUCKET/PREFIX)")
    common.add_argument("--select", default="", help="`sitecap archive ls` options choosing the sessions, e.g. \"--site S --kind uav\" (default: all)")
    common.add_argument("--address", help="Ray cluster (auto, ray://HOST:PORT); default: a local one")
    common.add_argument("--workers", type=int, default=os.cpu_count(), help="CPUs of the local cluster")
    common.add_argument("--retries", type=int, default=3, help="Ray's retries of a task whose worker died")
    common.add_argument("--store-tries", type=int, default=6, help="tries of a command that finds the store unreachable")
    common.add_argument("--backoff", type=float, default=0.5, help="first wait between those tries (s; doubles)")
    common.add_argument("--wheel", help="the sitecap wheel, installed on every worker (runtime_env pip)")
    common.add_argument("--json", action="store_true")
    r = sub.add_parser("replay", parents=[common], help="replay every selected session into the store")
    r.add_argument("--pipeline", required=True)
    r.add_argument("--models", default="models", help="model registry, at the same path on every node")
    for name in ("metrics", "compare"):
        m = sub.add_parser(name, parents=[common], help=f"`sitecap {name}` over the selected sessions' runs")
        if name == "metrics":
            m.add_argument("--pipeline", required=True, help="whose runs to score")
        else:
            m.add_argument("--a", required=True, help="side A's pipeline")
            m.add_argument("--b", required=True, help="side B's pipeline")
            m.add_argument("--resamples", type=int, default=1000)
            m.add_argument("--seed", type=int, default=0)
        m.add_argument("--out", required=True)
        m.add_argument("--sign-key")
        m.add_argument("--push", action="store_true", help="also push the directory into the store")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    opts = {
        "tries": args.store_tries,
        "backoff": args.backoff,
        "env": forwarded_env(),
    }
    cat = Catalog(args.archive, worker_env(opts), args.store_tries, args.backoff)
    try:
        ray = connect(args)
        run = {"replay": cmd_replay, "metrics": cmd_metrics, "compare": cmd_compare}[args.what]
        return run(args, ray, cat, opts)
    except (RuntimeError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    # The tasks' functions from the importable module, not from __main__: Ray then pickles
    # them by reference, and each worker process keeps one module (and so one _WORKERS).
    from sitecap import fleet

    sys.exit(fleet.main())
