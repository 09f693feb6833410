"""``torchrecon batch JOBS.yaml``: run matte / surface / fullmodel over many captures.

JOBS.yaml (format ``torchrecon.batch`` v1, docs/scale.md)::

    format: torchrecon.batch
    version: 1
    out: batch_out                     # the jobs' folders (relative to this file)
    jobs:
      - name: cup                      # folder out/cup
        command: surface               # matte, surface or fullmodel (if installed)
        inputs: [cup/front.npz, cup/back.npz]   # relative to this file
        args: [--scale, "0.5"]         # further flags of the command

Every job runs ``torchrecon COMMAND INPUTS --out out/NAME[/matte.npz] ARGS`` on the executor
(``--executor local --workers K`` or ``--executor ray --address ADDR``), with its output and
log in ``out/NAME/``. A job is marked done (``out/NAME/job.json``, written atomically) only
after its command returned 0; a rerun skips done jobs and runs the rest. Every input is
checked before anything runs: a missing capture is one line and no job starts. The summary
table (printed, and ``out/batch.json``) lists each job's status, time and figures.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import time
from pathlib import Path

from torchrecon.cli.dataset import add_executor_options, executor_from_args

FORMAT = "torchrecon.batch"
COMMANDS = {"matte": "matte.npz", "surface": "", "fullmodel": ""}  # where --out points
JOB_FILE = "job.json"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch",
        help="run matte / surface / fullmodel jobs over many captures (local or Ray)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("jobs", type=Path, help="the job list (YAML)")
    p.add_argument("--out", type=Path, help="the jobs' folders (default: the file's 'out')")
    add_executor_options(p)
    p.add_argument("--rerun", action="store_true", help="run done jobs again")
    p.set_defaults(func=run)


def _available() -> set[str]:
    from torchrecon.cli import build_parser

    for action in build_parser()._actions:
        if action.dest == "command":
            return set(action.choices)
    return set()


def load_jobs(path: Path, out: Path | None = None) -> tuple[Path, list[dict]]:
    """The output folder and the checked jobs of a job list: ``{"name", "command", "argv",
    "dir"}`` each, argv without the leading ``torchrecon``.

    Raises:
        FormatError: a malformed list, an unknown or uninstalled command, a duplicate name, or
            a missing input (one line naming the job and the input).
    """
    from torchrecon.config import check_header, check_keys, load_yaml_mapping
    from torchrecon.errors import FormatError

    doc = load_yaml_mapping(path, "job list")
    check_header(doc, FORMAT, 1, str(path), "job list")
    check_keys(doc, ("format", "version", "out", "jobs"), str(path))
    base = path.parent
    root = out or base / str(doc.get("out") or "batch_out")
    jobs_in = doc.get("jobs")
    if not isinstance(jobs_in, list) or not jobs_in:
        raise FormatError(f"{path}: field 'jobs': expected a list of jobs, found {jobs_in!r}")
    available = _available()
    jobs, names = [], set()
    for k, j in enumerate(jobs_in):
        where = f"{path}: job {k}"
        if not isinstance(j, dict):
            raise FormatError(f"{where}: expected a mapping, found {type(j).__name__}")
        check_keys(j, ("name", "command", "inputs", "args"), where)
        name, cmd = j.get("name"), j.get("command")
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            raise FormatError(f"{where}: field 'name': expected a folder name, found {name!r}")
        if name in names:
            raise FormatError(f"{where}: field 'name': expected a new name, found {name!r} again")
        names.add(name)
        if cmd not in COMMANDS or cmd not in available:
            have = [c for c in COMMANDS if c in available]
            raise FormatError(f"{where} ({name}): field 'command': expected one of {have}, "
                              f"found {cmd!r}")  # fmt: skip
        inputs, args = j.get("inputs") or [], j.get("args") or []
        if not isinstance(inputs, list) or not all(isinstance(x, str) for x in inputs):
            raise FormatError(f"{where} ({name}): field 'inputs': expected a list of paths")
        if not isinstance(args, list) or not all(isinstance(x, (str, int, float)) for x in args):
            raise FormatError(f"{where} ({name}): field 'args': expected a list of flags")
        paths = [base / x for x in inputs]
        for p in paths:
            if not p.exists():
                raise FormatError(f"{where} ({name}): input {p}: expected a file or folder, "
                                  f"found none")  # fmt: skip
        d = root / name
        target = d / COMMANDS[cmd] if COMMANDS[cmd] else d
        argv = [cmd, *map(str, paths), "--out", str(target), *map(str, args)]
        if "--quiet" not in argv and cmd in ("matte", "surface"):
            argv.append("--quiet")
        jobs.append({"name": name, "command": cmd, "argv": argv, "dir": str(d)})
    return root, jobs


def run_job(argv: list[str], job_dir: str) -> dict:
    """Run one job in this process (the executors' task): the command's output goes to
    ``job_dir/log.txt``; ``job.json`` is written, atomically, only when it returned 0."""
    from torchrecon.cli import main
    from torchrecon.fileio import atomic_write_json, atomic_write_text

    d = Path(job_dir)
    d.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse errors
            rc = exc.code if isinstance(exc.code, int) else 2
        except Exception as exc:  # noqa: BLE001 (a job's failure is reported, not raised)
            print(f"torchrecon {argv[0]}: error: {type(exc).__name__}: {exc}")
            rc = 1
    seconds = time.perf_counter() - t0
    log = buf.getvalue()
    atomic_write_text(d / "log.txt", log)
    last = [ln for ln in log.replace("\r", "\n").splitlines() if ln.strip()]
    rec = {"argv": argv, "rc": rc, "seconds": seconds, "message": last[-1] if last else ""}
    if rc == 0:
        atomic_write_json(d / JOB_FILE, {"format": "torchrecon.batch_job", "version": 1,
                                         "status": "done", **rec})  # fmt: skip
    return rec


def _done(job: dict) -> dict | None:
    p = Path(job["dir"]) / JOB_FILE
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return doc if doc.get("status") == "done" and doc.get("argv") == job["argv"] else None


def _figures(job: dict) -> str:
    """Key figures of a finished job from its documented outputs (surface: IOR, energy)."""
    s = Path(job["dir"]) / "summary.json"
    if job["command"] == "surface" and s.is_file():
        try:
            doc = json.loads(s.read_text())
            return f"ior {doc['ior']:.4f}, energy {doc['energy']:.3g}"
        except (OSError, KeyError, TypeError, ValueError, json.JSONDecodeError):
            return ""
    return ""


def run(args) -> int:
    from torchrecon.config import write_resolved_settings
    from torchrecon.fileio import atomic_write_json

    root, jobs = load_jobs(args.jobs, args.out)
    write_resolved_settings(
        root, "batch",
        {"jobs_file": args.jobs, "executor": args.executor, "workers": args.workers,
         "address": args.address, "rerun": args.rerun, "jobs": jobs},
    )  # fmt: skip
    todo = [j for j in jobs if args.rerun or _done(j) is None]
    results: dict[str, dict] = {}
    for j in jobs:
        if j not in todo:
            results[j["name"]] = {**_done(j), "status": "done (before)"}
    startup = run_s = 0.0
    if todo:
        t0 = time.perf_counter()
        ex = executor_from_args(args)
        try:  # every worker started, the stages imported, before the jobs' clock
            ex.warm_up(("torchrecon.cli", "torchrecon.cli.batch"))
            t1 = time.perf_counter()
            startup = t1 - t0
            tasks = ((j["name"], (j["argv"], j["dir"])) for j in todo)
            for name, rec in ex.imap_unordered(run_job, tasks):
                results[name] = {**rec, "status": "done" if rec["rc"] == 0 else "failed"}
                print(f"batch: {name}: {results[name]['status']} ({rec['seconds']:.1f} s)",
                      flush=True)  # fmt: skip
            run_s = time.perf_counter() - t1
        finally:
            ex.close()
    rows = []
    print(f"\n{'job':<20} {'command':<10} {'status':<14} {'time (s)':>9}  figures / message")
    for j in jobs:
        r = results[j["name"]]
        fig = _figures(j) if r["status"].startswith("done") else r.get("message", "")
        rows.append({"name": j["name"], "command": j["command"], "status": r["status"],
                     "seconds": r["seconds"], "figures": fig, "dir": j["dir"]})  # fmt: skip
        print(f"{j['name']:<20} {j['command']:<10} {r['status']:<14} {r['seconds']:>9.1f}  {fig}")
    atomic_write_json(root / "batch.json", {"format": FORMAT + "_summary", "version": 1,
                                            "jobs": rows, "startup_s": startup,
                                            "run_s": run_s})  # fmt: skip
    n_failed = sum(r["status"] == "failed" for r in rows)
    print(f"batch: {len(rows) - n_failed} of {len(rows)} jobs done -> {root}")
    return 1 if n_failed else 0
