"""The ``salience`` command: serve, worker, run, submit, verify-signature, jobs,
train-attention, train-saliency, openapi."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from service.intake.errors import IntakeError

log = logging.getLogger("salience")


# helpers ------------------------------------------------------------------------------

def _apply_data_dir(args) -> None:
    # Children (worker processes, uvicorn's app factory) read settings from the
    # environment, so flags become environment variables before anything starts.
    if getattr(args, "data_dir", None):
        os.environ["SALIENCE_DATA_DIR"] = str(Path(args.data_dir).resolve())


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def build_spec(spec_path: str | None, method_args: list[str] | None,
               param_args: list[str] | None, simplifier: str | None = None,
               lod_args: list[str] | None = None, smooth: bool = False,
               sample: int | None = None, segment: str | None = None,
               integrate: bool = False) -> dict:
    """The JSON spec from ``--spec`` plus the ``-m``/``-p``/``--simplifier``/``--lod``/
    ``--smooth``/``--sample``/``--segment``/``--integrate`` shorthands."""
    spec: dict = json.loads(Path(spec_path).read_text()) if spec_path else {}
    if integrate:
        spec["integrate"] = spec.get("integrate") or {}
    if smooth:
        spec["smooth"] = spec.get("smooth") or {}
    if sample is not None:
        spec["sample"] = {**(spec.get("sample") or {}), "points": sample}
    if segment:
        spec["segment"] = {**(spec.get("segment") or {}), "saliency": segment}
    if simplifier:
        spec["simplifier"] = {**(spec.get("simplifier") or {}), "name": simplifier}
    if lod_args:
        spec["lods"] = [{"faces": int(v)} if float(v) >= 1 else float(v) for v in lod_args]
    if method_args:
        given = spec.get("methods") or {}
        if isinstance(given, list):
            given = {m: {} for m in given}
        spec["methods"] = {m: dict(given.get(m, {})) for m in method_args}
    for item in param_args or []:
        if "=" not in item:
            raise SystemExit(f"-p expects key=value or method.key=value, got {item!r}")
        key, value = item.split("=", 1)
        names = spec.get("methods") or {"learned": {}}
        if isinstance(names, list):
            names = {m: {} for m in names}
        if "." in key and key.split(".", 1)[0] in names:
            method, key = key.split(".", 1)
        elif len(names) == 1:
            method = next(iter(names))
        else:
            raise SystemExit(f"-p {item!r}: several methods given; write METHOD.{key}=...")
        names[method][key] = _parse_value(value)
        spec["methods"] = names
    return spec


class _Bar:
    """A tqdm progress bar fed with ``(fraction, stage)`` reports."""

    def __init__(self, enabled: bool, prefix: str = ""):
        self.bar = None
        self.prefix = prefix
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=1000, unit="‰", bar_format="{l_bar}{bar}| {elapsed}<{remaining}",
                            file=sys.stderr)

    def __call__(self, fraction: float, stage: str) -> None:
        if self.bar is None:
            return
        self.bar.set_description_str((self.prefix + stage)[:40].ljust(40))
        self.bar.n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# commands -----------------------------------------------------------------------------

def cmd_serve(args) -> int:
    _apply_data_dir(args)
    import uvicorn

    from workers.config import load_settings
    from workers.lifetime import PoolBusy

    settings = load_settings()
    if args.host not in ("127.0.0.1", "localhost", "::1") and not settings.api_keys:
        log.warning("serving on %s without SALIENCE_API_KEYS: anyone who can reach it can "
                    "submit jobs", args.host)
    lock = None
    if args.workers > 0:
        try:  # before the port is bound: a second pool refuses, and says why
            lock = _pool_lock(settings)
        except PoolBusy as exc:
            print(f"salience serve: {exc}", file=sys.stderr)
            return 3
    stop = threading.Event()
    worker: list[subprocess.Popen] = []

    def start_worker():
        # The pool dies with this process (--parent-pid: a parent-death signal), and
        # shares its pool lock (--lock-fd), so the lock is free only once both are gone.
        cmd = [sys.executable, "-m", "service.cli", "worker", "--workers", str(args.workers),
               "--parent-pid", str(os.getpid())]
        fds: tuple[int, ...] = ()
        if lock is not None:
            cmd += ["--lock-fd", str(lock.fd)]
            fds = (lock.fd,)
        # Its own process group, so that a stuck pool can be killed whole below.
        worker[:] = [subprocess.Popen(cmd, process_group=0, pass_fds=fds)]

    def supervise():
        while not stop.wait(1.0):
            if worker and worker[0].poll() is not None:
                log.error("worker pool exited with %s; restarting it", worker[0].returncode)
                start_worker()

    if args.workers > 0:
        start_worker()
        threading.Thread(target=supervise, daemon=True).start()
    def _terminate(signum, _frame):
        raise SystemExit(128 + signum)

    # uvicorn re-raises the signal that stopped it once it has shut down; with this
    # handler in place that becomes SystemExit here, so the worker pool is stopped too.
    signal.signal(signal.SIGTERM, _terminate)
    try:
        uvicorn.run("service.app:create_app", factory=True, host=args.host, port=args.port,
                    log_level=args.log_level)
    finally:
        stop.set()
        for p in worker:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    return 0


def cmd_worker(args) -> int:
    _apply_data_dir(args)
    from workers.config import load_settings
    from workers.consumer import run_consumer
    from workers.lifetime import PoolBusy, PoolLock, die_with_parent

    if args.parent_pid is not None:  # started by `salience serve`: stop when it goes
        die_with_parent(signal.SIGTERM, args.parent_pid)
    settings = load_settings()
    try:
        if args.lock_fd is not None:
            lock = PoolLock.inherited(args.lock_fd, settings.data_dir)
        else:
            lock = _pool_lock(settings)
    except PoolBusy as exc:
        print(f"salience worker: {exc}", file=sys.stderr)
        return 3
    stop = _start_deliveries(settings)
    try:
        run_consumer(settings, args.workers)
    finally:
        stop.set()
        if lock is not None:
            lock.release()
    return 0


def _start_deliveries(settings) -> threading.Event:
    """The callback delivery loop, a thread of the pool's consumer process
    (workers/webhooks/engine.py), on a job store of its own. Set the event to stop it."""
    from service.webhooks import render_job
    from workers.store.jobstore import JobStore
    from workers.webhooks.engine import DeliveryLoop, WebhookSettings

    store = JobStore(settings.database_url)  # (its tables: the loop waits for them)
    stop = threading.Event()
    DeliveryLoop(store, WebhookSettings.from_settings(settings), render_job).start(stop)
    return stop


def _pool_lock(settings):
    """The data directory's pool lock where the queue is the SQLite file in it (one pool
    per queue file); None on Redis, where pools on several hosts share one queue."""
    from workers.lifetime import PoolLock

    return None if settings.redis_url else PoolLock.acquire(settings.data_dir)


def cmd_run(args) -> int:
    if args.each:
        return _run_each(args)
    paths = [Path(m) for m in args.mesh]
    for path in paths:
        if not path.is_file():
            print(f"salience run: no such file: {path}", file=sys.stderr)
            return 2
    # The bar is up before the pipeline's imports (numpy, trimesh, scipy: seconds).
    bar = _Bar(not args.quiet)
    bar(0.0, "start")
    result = _run_one(args, paths, Path(args.output), bar)
    if isinstance(result, int):
        return result
    print(json.dumps(result, indent=2))
    return 0


def _run_one(args, paths: list[Path], output: Path, bar) -> dict | int:
    """One job of ``salience run`` in this process: the summary printed, or the exit
    status (2: bad spec or input, 1: the mesh cannot be used) after saying why."""
    from service.intake.local import prepare_files
    from workers.spec import SpecError, resolve_spec

    tmp = tempfile.TemporaryDirectory()
    try:
        spec = resolve_spec(build_spec(args.spec, args.method, args.param, args.simplifier,
                                       args.lod, args.smooth, args.sample, args.segment,
                                       args.integrate))
        # The same steps as the HTTP door: unpack .gz, embed a glTF's files, pack frames
        # (or scans).
        f = prepare_files(paths, Path(tmp.name), args.format, spec.integrate is not None)
    except SpecError as exc:
        tmp.cleanup()
        bar.close()
        print(f"salience run: invalid spec: {exc}", file=sys.stderr)
        return 2
    except IntakeError as exc:
        tmp.cleanup()
        bar.close()
        print(f"salience run: {paths[0]}: {exc}", file=sys.stderr)
        return 2
    from workers.mesh.errors import MeshError
    from workers.pipeline import run_pipeline

    try:
        # An OBJ's material library and textures are read from beside it.
        resources = paths[0].parent if f.format == "obj" and len(paths) == 1 else None
        result = run_pipeline(f.path, f.format, spec, output, bar, resources)
    except MeshError as exc:
        bar.close()
        print(f"salience run: {paths[0]}: {exc.code}: {exc.message}", file=sys.stderr)
        return 1
    finally:
        tmp.cleanup()
    bar.close()
    total = sum(result.timings.values())
    return {"output": str(output.resolve()), "artifacts": result.artifacts,
            "timings_s": result.timings, "total_s": round(total, 3)}


def each_inputs(items: list[str]) -> list[Path]:
    """``--each``'s models: each file given, and the mesh files (by extension, also
    ``.gz``; sorted by name) directly inside each folder given."""
    from service.intake.formats import EXTENSIONS

    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.is_file() and any(
                f.name.lower().endswith(ext) or f.name.lower().endswith(ext + ".gz")
                for ext in EXTENSIONS))
        else:
            out.append(p)
    return out


def _run_each(args) -> int:
    """``salience run --each A B DIR -o OUT``: one job per model, one after another in
    this process (imports and compiled kernels loaded once), into ``OUT/<name>/``
    (``<name>``: the file name without its extensions; a repeated name gets ``-2``,
    ``-3``, ...). A model that fails is reported and skipped; the exit status is that
    of the worst failure (0 when all succeeded). Prints one JSON list: per model its
    ``input`` and either the summary ``salience run`` prints or ``"exit_status"``."""
    models = each_inputs(args.mesh)
    if not models:
        print("salience run --each: no mesh files given", file=sys.stderr)
        return 2
    out = Path(args.output)
    names: dict[str, int] = {}
    summary, status = [], 0
    for i, path in enumerate(models):
        name = path.name.split(".")[0] or path.name
        names[name] = names.get(name, 0) + 1
        if names[name] > 1:
            name = f"{name}-{names[name]}"
        if not path.is_file():
            print(f"salience run: no such file: {path}", file=sys.stderr)
            result: dict | int = 2
        else:
            bar = _Bar(not args.quiet, f"[{i + 1}/{len(models)}] ")
            bar(0.0, "start")
            result = _run_one(args, [path], out / name, bar)
        if isinstance(result, int):
            status = max(status, result)
            summary.append({"input": str(path), "exit_status": result})
        else:
            summary.append({"input": str(path), **result})
    print(json.dumps(summary, indent=2))
    return status


def _client(args):
    import httpx

    headers = {"X-API-Key": args.api_key} if args.api_key else {}
    return httpx.Client(base_url=args.server.rstrip("/"), headers=headers, timeout=60)


def cmd_submit(args) -> int:
    spec = build_spec(args.spec, args.method, args.param, args.simplifier, args.lod,
                      args.smooth, args.sample, args.segment, args.integrate)
    if args.callback:
        spec["callback"] = {"url": args.callback}
        if args.callback_event:
            spec["callback"]["events"] = args.callback_event
    headers = {"Idempotency-Key": args.idempotency_key} if args.idempotency_key else {}
    paths = [Path(m) for m in args.mesh]
    with tempfile.TemporaryDirectory() as tmp, _client(args) as client:
        if len(paths) == 1 and paths[0].suffix.lower() == ".gltf":
            from service.intake.local import self_contained_gltf

            try:
                paths = [self_contained_gltf(paths[0], Path(tmp))]
            except IntakeError as exc:
                print(f"salience submit: {exc}", file=sys.stderr)
                return 2
        handles = [open(p, "rb") for p in paths]
        try:
            r = client.post("/v1/jobs", files=[("file", (p.name, fh))
                                               for p, fh in zip(paths, handles, strict=True)],
                            data={"spec": json.dumps(spec)}, headers=headers)
        finally:
            for fh in handles:
                fh.close()
        if r.status_code >= 400:
            print(f"salience submit: HTTP {r.status_code}: {r.text}", file=sys.stderr)
            return 1
        job = r.json()
        if not args.wait:
            print(json.dumps(job, indent=2))
            return 0
        bar = _Bar(not args.quiet)
        while job["status"] in ("queued", "running"):
            bar(job["progress"]["fraction"], job["progress"]["stage"] or job["status"])
            # Long poll: answers at once when the job ends, else after 0.5 s with progress.
            job = client.get(f"/v1/jobs/{job['id']}", params={"wait": 0.5}).json()
        bar(job["progress"]["fraction"], job["status"])
        bar.close()
        if job["status"] != "succeeded":
            err = job.get("error") or {}
            print(f"salience submit: job {job['status']}: {err.get('code')}: "
                  f"{err.get('message')}", file=sys.stderr)
            return 1
        if args.output:
            out = Path(args.output)
            out.mkdir(parents=True, exist_ok=True)
            for a in job["artifacts"]:
                (out / a["name"]).write_bytes(client.get(a["url"]).content)
        print(json.dumps(job, indent=2))
    return 0


def cmd_verify_signature(args) -> int:
    from workers.webhooks.signing import verify

    if not args.secret:
        print("salience verify-signature: --secret (or SALIENCE_WEBHOOK_KEY_SECRET) is "
              "required", file=sys.stderr)
        return 2
    body = Path(args.body).read_bytes() if args.body else sys.stdin.buffer.read()
    ok = verify(args.secret, args.header, body, args.tolerance)
    print("valid" if ok else "invalid: wrong secret, altered body, or too old")
    return 0 if ok else 1


def cmd_jobs(args) -> int:
    with _client(args) as client:
        r = client.get("/v1/jobs", params={"limit": args.limit})
        if r.status_code >= 400:
            print(f"salience jobs: HTTP {r.status_code}: {r.text}", file=sys.stderr)
            return 1
        for j in r.json()["jobs"]:
            print(f"{j['id']}  {j['status']:<9}  {j['progress']['fraction']:>4.0%}  "
                  f"{j['created_at']}  {j['input']['name']}")
    return 0


def openapi_document() -> dict:
    """The OpenAPI document, independent of the environment it is generated in."""
    from service.app import create_app
    from workers.config import load_settings

    with tempfile.TemporaryDirectory() as tmp:
        settings = load_settings(tmp).with_(redis_url=None,
                                            database_url=f"sqlite:///{tmp}/jobs.sqlite3",
                                            api_keys=())
        return create_app(settings).openapi()


def cmd_openapi(args) -> int:
    text = json.dumps(openapi_document(), indent=2, sort_keys=True) + "\n"
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
    return 0


def cmd_train_attention(args) -> int:
    """Train the visual-attention SVM (Rouhafzay & Cretu, Sec. 3.4) on a fixation dataset."""
    from workers.saliency.visual_attention.method import Params
    from workers.saliency.visual_attention.svm import save_model
    from workers.saliency.visual_attention.training import train_from_folder

    given = json.loads(args.params) if args.params else {}
    if args.size:
        w, h = (int(x) for x in args.size.lower().split("x"))
        given.update(image_width=w, image_height=h)
    if args.view_sets:
        given["view_sets"] = [int(x) for x in args.view_sets.split(",")]
    if args.up:
        given["up"] = args.up
    given.setdefault("svm_kernel", args.kernel)
    params = Params(**given)

    def report(fraction: float, stage: str) -> None:
        if not args.quiet:
            print(f"\r{fraction:6.1%} {stage:<40}", end="", file=sys.stderr, flush=True)

    model, summary = train_from_folder(args.data_dir, params, exclude=args.exclude or (),
                                       progress=report)
    if not args.quiet:
        print(file=sys.stderr)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    save_model(model, args.output)
    print(json.dumps({"model": str(Path(args.output).resolve()), "objects": summary,
                      "training_pixels": model.n_train,
                      "feature_weights": dict(zip(model.feature_names,
                                                  map(float, model.feature_weights),
                                                  strict=True))},
                     indent=2))
    return 0


def cmd_train_saliency(args) -> int:
    """Train the ``learned`` saliency model on meshes with eye-fixation files."""
    from workers.saliency.learned_training import train_from_folder

    def report(fraction: float, stage: str) -> None:
        if not args.quiet:
            print(f"\r{fraction:6.1%} {stage:<40}", end="", file=sys.stderr, flush=True)

    model = train_from_folder(args.data_dir, exclude=args.exclude or (), progress=report)
    if not args.quiet:
        print(file=sys.stderr)
    model.save(args.output)
    print(json.dumps({"model": str(Path(args.output).resolve()),
                      "meshes": [m["name"] for m in model.training["meshes"]],
                      "trees": int(len(model.tree_start))}, indent=2))
    return 0


def parser() -> argparse.ArgumentParser:
    from workers.config import load_settings

    env = load_settings()  # the SALIENCE_* defaults of the flags (and a bad one stops here)
    p = argparse.ArgumentParser(prog="salience", description=__doc__)
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug"])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="HTTP API plus worker processes (embedded default)")
    s.add_argument("--host", default=env.host)
    s.add_argument("--port", type=int, default=env.port)
    s.add_argument("--workers", type=int, default=env.workers,
                   help="worker processes to start beside the API (0: API only)")
    s.add_argument("--data-dir", help="uploads, artifacts, SQLite files (SALIENCE_DATA_DIR)")
    s.set_defaults(func=cmd_serve)

    w = sub.add_parser("worker", help="worker processes only (scale-out)")
    w.add_argument("--workers", type=int, default=env.workers)
    w.add_argument("--data-dir")
    # Set by `salience serve` for the pool it starts.
    w.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    w.add_argument("--lock-fd", type=int, help=argparse.SUPPRESS)
    w.set_defaults(func=cmd_worker)

    r = sub.add_parser("run", help="run the pipeline on one mesh in this process")
    r.add_argument("mesh", nargs="+",
                   help="a mesh, a zip of frames, an animated glTF, or several frame files; "
                   "with --each: models and folders of models")
    r.add_argument("-o", "--output", required=True,
                   help="output directory (with --each: one subdirectory per model)")
    r.add_argument("--each", action="store_true",
                   help="one job per model, in this one process, into OUTPUT/<name>/; a "
                   "folder stands for the mesh files in it; prints a JSON list")
    _spec_args(r)
    r.add_argument("--format", help="override the format detected from the file name")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    sb = sub.add_parser("submit", help="submit a mesh to a running server")
    sb.add_argument("mesh", nargs="+", help="a mesh, a zip of frames, or several frame files")
    _spec_args(sb)
    _server_args(sb, env)
    sb.add_argument("--wait", action="store_true", help="poll with a progress bar until done")
    sb.add_argument("-o", "--output", help="with --wait: download the artifacts here")
    sb.add_argument("-q", "--quiet", action="store_true")
    sb.add_argument("--callback", metavar="URL",
                    help="POST the job's events to this URL, signed (spec.callback.url)")
    sb.add_argument("--callback-event", action="append", metavar="EVENT",
                    choices=["succeeded", "failed", "cancelled", "progress"],
                    help="an event to deliver (repeatable; default succeeded, failed, "
                    "cancelled)")
    sb.add_argument("--idempotency-key", metavar="KEY",
                    help="send Idempotency-Key: a retried submission returns the first job")
    sb.set_defaults(func=cmd_submit)

    vs = sub.add_parser("verify-signature",
                        help="check a callback's Salience-Signature over a body (stdin)")
    vs.add_argument("--secret", default=os.environ.get("SALIENCE_WEBHOOK_KEY_SECRET"),
                    help="the key's secret (GET /v1/webhook-secret; "
                    "SALIENCE_WEBHOOK_KEY_SECRET)")
    vs.add_argument("--header", required=True, help="the Salience-Signature header's value")
    vs.add_argument("--tolerance", type=float, default=300,
                    help="oldest signature accepted, in seconds (default 300)")
    vs.add_argument("body", nargs="?", help="file with the raw body (default: stdin)")
    vs.set_defaults(func=cmd_verify_signature)

    j = sub.add_parser("jobs", help="list jobs on a running server")
    _server_args(j, env)
    j.add_argument("--limit", type=int, default=20)
    j.set_defaults(func=cmd_jobs)

    t = _training_parser(sub, "train-attention",
                         "train the visual_attention SVM on meshes with fixation files",
                         "folder with meshes/<name>.obj.gz and fixations/<name>.txt.gz (rows "
                         "X Y Z Nx Ny Nz time binTerm)", "model file to write (joblib)")
    t.add_argument("--size", help="view size WxH (default the method's 600x450)")
    t.add_argument("--view-sets", help="comma-separated view-set indices 0-17 (default all)")
    t.add_argument("--up", choices=["y", "z"], help="the meshes' up axis (default y)")
    t.add_argument("--params", help="JSON object of visual_attention params")
    t.add_argument("--kernel", choices=["linear", "rbf"], default="linear",
                   help="SVM kernel (default linear: one model for all objects generalises to "
                   "new meshes with it, not with rbf, in benchmarks/fidelity.py --svm-loo)")
    t.set_defaults(func=cmd_train_attention)

    ts = _training_parser(sub, "train-saliency",
                          "train the learned saliency model on meshes with fixation files",
                          "folder with meshes/<name>.obj[.gz] and fixations/<name>.txt[.gz] "
                          "(rows X Y Z Nx Ny Nz time binTerm)",
                          "model file to write (.npz, no pickle)")
    ts.set_defaults(func=cmd_train_saliency)

    o = sub.add_parser("openapi", help="write the OpenAPI document")
    o.add_argument("-o", "--output", default="openapi/openapi.json")
    o.set_defaults(func=cmd_openapi)
    return p


def _training_parser(sub, name: str, help: str, data_help: str,
                     output_help: str) -> argparse.ArgumentParser:
    """A training command's parser: the data folder, the model file, --exclude, -q."""
    p = sub.add_parser(name, help=help)
    p.add_argument("data_dir", help=data_help)
    p.add_argument("-o", "--output", required=True, help=output_help)
    p.add_argument("--exclude", action="append", help="object name to leave out (repeatable)")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def _spec_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--spec", help="JSON job spec file (the same spec the API takes)")
    p.add_argument("-m", "--method", action="append",
                   help="saliency method (repeatable; default learned); shorthand for "
                   "spec.methods")
    p.add_argument("-p", "--param", action="append",
                   help="method parameter: key=value (one method) or METHOD.key=value")
    p.add_argument("--simplifier", help="simplifier for the LODs (default saliency_weighted)")
    p.add_argument("--lod", action="append",
                   help="a level of detail: a ratio in (0, 1) or a face count (repeatable)")
    p.add_argument("--smooth", action="store_true",
                   help="write smoothed.glb: saliency-guided Laplacian smoothing "
                   "(spec.smooth; s = 10, floor 0.05 unless the spec file says otherwise)")
    p.add_argument("--sample", type=int, metavar="N",
                   help="write samples.ply/.npz: N blue-noise points, denser where the map "
                   "is higher (spec.sample.points)")
    p.add_argument("--segment", metavar="METHOD",
                   help="salient-region segmentation of METHOD's per-scale maps (002 Sec. "
                   "5.2; spectral or lee2005, which must be among the methods); shorthand "
                   "for spec.segment")
    p.add_argument("--integrate", action="store_true",
                   help="the files are two or more registered range scans: integrate them "
                   "guided by their salient regions (002 Sec. 5.3) into integrated.ply/.glb "
                   "(spec.integrate; needs -m spectral or -m lee2005)")


def _server_args(p: argparse.ArgumentParser, env) -> None:
    p.add_argument("--server", default=env.server)
    p.add_argument("--api-key", default=env.api_key)


def main(argv: list[str] | None = None) -> int:
    try:
        p = parser()
    except ValueError as exc:  # a SALIENCE_* variable that does not parse
        print(f"salience: {exc}", file=sys.stderr)
        return 2
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
