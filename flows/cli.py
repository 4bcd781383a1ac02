"""The `vlmvac` command line: demo, backfill, day, report, sql, serve.

vlmvac demo                                   # the paper's 9-day protocol, offline, then the table
vlmvac backfill --days 9 --methods replay,naive,cumulative --seeds 0
vlmvac report
vlmvac sql "SELECT day, method, f1, queries, energy_j FROM daily_metrics ORDER BY 1, 2"
vlmvac serve --cron "0 2 * * *"
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import flows  # noqa: F401  (sets Prefect's offline environment before prefect is imported)
from vlmvac.config import (
    BASES,
    DEVICES,
    METHODS,
    OOD_GATES,
    PAPER_METHODS,
    RunConfig,
    default_storage,
)

# Run options shared by every command that runs days: RunConfig field -> help.
RUN_OPTIONS = {
    "frames_per_day": "frames per virtual day (the paper: about 270)",
    "image_size": "frame side in pixels for the synthetic world and the student",
    "gate_threshold": "a frame goes to the teacher when no student box reaches this confidence",
    "ood_gate": "familiarity: the gate also asks about frames unlike the student's training "
    "frames (confidence x familiarity; our one documented deviation from the paper, which never "
    "enters a metric); none: the paper's confidence-only gate",
    "teacher": "teacher backend: simulated (offline, answers from the world's truth) or openai "
    "(any OpenAI-compatible chat endpoint: GPT-4o, vLLM, Ollama, LM Studio; key from OPENAI_API_KEY)",
    "teacher_model": "model name sent to the OpenAI-compatible endpoint",
    "teacher_base_url": "OpenAI-compatible endpoint, e.g. http://localhost:11434/v1 (default: OpenAI)",
    "teacher_timeout_s": "per-request timeout of the VLM teacher (seconds)",
    "teacher_api_key_secret": "name of a Prefect Secret block holding the API key (for deployments)",
    "teacher_concurrency": "teacher requests in flight at once",
    "teacher_error_rate": "simulated teacher: fraction of wrong answers",
    "grounder": "grounding backend: simulated, owlvit or owlv2 (local weights only)",
    "grounder_model": "local folder (or HF cache id) of the OWL-ViT/OWLv2 weights",
    "max_queries_per_day": "teacher budget per day; uncertain frames beyond it are recorded as deferred",
    "embedder": "answer embeddings: minilm (all-MiniLM-L6-v2, bundled), tfidf (model-free) or "
    "openai (OpenAI embeddings via --teacher-base-url's endpoint, cached)",
    "embedder_model": "model for --embedder openai (text-embedding-3-small, text-embedding-ada-002)",
    "buffer_size": "replay buffer size (frames trained each night)",
    "image_features": "image features that vision-replay clusters: colour, student",
    "n_clusters": "k-means clusters for language replay",
    "student": "student detector: builtin (compact torch detector, CPU-friendly) or yolov8n "
    "(ultralytics, pip install -e .[yolo])",
    "student_weights": "YOLOv8n weights (.pt) to start from; without, yolov8n.yaml from random init",
    "base": "the base every method starts from (and cumulative restarts from): pretrained (the "
    "built-in student pretrained on other floors and objects, like COCO for YOLOv8n; built once "
    "and cached) or scratch (random init, an ablation)",
    "pretrain_frames": "frames of the pretraining world for the built-in student's base",
    "pretrain_epochs": "epochs of pretraining for the built-in student's base",
    "base_dir": "folder where pretrained bases are cached (default: STORAGE/base)",
    "device": "torch device for YOLOv8n (cpu or cuda)",
    "epochs": "training epochs per night, the same for every method (the paper: 100 on a GPU)",
    "max_train_seconds": "cap on training time per night (seconds); off by default because a "
    "wall-clock cap gives methods unequal budgets and breaks comparability",
    "holdout_frames": "held-out frames per room seen so far, scored after each night "
    "(forgetting); 0: off",
    "audit_fraction": "share of confident frames also asked, only to score the student against "
    "the teacher, never trained on (default: all with the simulated teacher, 5%% with a real one)",
    "energy_idle_s": "with NVML, idle GPU power is averaged over this long before each night's "
    "training and subtracted (the paper's protocol)",
    "threads": "torch CPU threads (0: up to 2)",
    "source": "frame source: world (the synthetic household), folder:PATH (image files; "
    "subfolders are days in name order), video:PATH[@K] (every K-th frame), "
    "rosbag:PATH[#TOPIC][@K] (a ROS 2/ROS 1 bag camera topic; a folder of bags is one day per bag)",
}
# options whose default is None; others are str
OPTIONAL_TYPES = {"max_queries_per_day": int, "max_train_seconds": float, "audit_fraction": float}
CHOICES = {"ood_gate": OOD_GATES, "base": BASES, "device": DEVICES}


def _add_run_options(p: argparse.ArgumentParser) -> None:
    base = RunConfig()
    for name, help_ in RUN_OPTIONS.items():
        default = getattr(base, name)
        kind = OPTIONAL_TYPES.get(name, str) if default is None else type(default)
        p.add_argument(
            f"--{name.replace('_', '-')}",
            dest=name,
            type=kind,
            default=default,
            choices=CHOICES.get(name),
            help=f"{help_} (default: {default})",
        )
    _add_storage(p)


def _add_storage(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--storage",
        type=Path,
        default=default_storage(),
        help="data root: Parquet pool, DuckDB catalog, checkpoints (default: $VLMVAC_STORAGE or ./storage)",
    )


def _add_workers(p: argparse.ArgumentParser) -> None:
    default = min(2, os.cpu_count() or 1)
    p.add_argument(
        "--workers",
        type=int,
        default=default,
        help="runs (method x seed) side by side, one torch thread each "
        f"(default: {default}, one per core up to 2)",
    )


def _config(args: argparse.Namespace, **over) -> dict:
    d = {name: getattr(args, name) for name in RUN_OPTIONS}
    d["storage"] = str(args.storage)
    d.update(over)
    return RunConfig.from_dict(d).to_dict()


def _csv(s: str, kind=str) -> list:
    return [kind(x.strip()) for x in s.split(",") if x.strip()]


def _methods(s: str) -> list[str]:
    methods = _csv(s)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {', '.join(bad)}; choose from {', '.join(METHODS)}"
        )
    return methods


def cmd_backfill(args: argparse.Namespace) -> int:
    from flows.day import backfill
    from vlmvac import report

    t0 = time.perf_counter()
    backfill(_config(args), args.days, args.methods, args.seeds, args.force, args.workers)
    print(report.render(args.storage, plots=not args.no_plots))
    print(f"\nwall time {time.perf_counter() - t0:.0f} s")
    return 0


DEMO_EPOCHS = 6  # the demo's equal budget per night: the paper's protocol, fit for ~10 min


def _protocol_storage(args: argparse.Namespace, name: str) -> None:
    """Runs of demo/reproduce go to STORAGE/NAME; the pretrained base is shared at STORAGE/base."""
    if args.base_dir is None:
        args.base_dir = str(args.storage / "base")
    args.storage = args.storage / name


def cmd_demo(args: argparse.Namespace) -> int:
    args.days, args.methods, args.seeds = 9, list(PAPER_METHODS), [0]
    _protocol_storage(args, "demo")
    print(
        f"vlmvac demo: the paper's protocol (9 virtual days x {', '.join(PAPER_METHODS)}) on the "
        f"synthetic world with a smaller budget, {args.epochs} epochs a night for every method "
        f"(the paper: 100; `vlmvac reproduce` runs the full one); storage {args.storage}"
    )
    return cmd_backfill(args)


def cmd_reproduce(args: argparse.Namespace) -> int:
    import json

    from flows.day import backfill
    from vlmvac import report

    _protocol_storage(args, "reproduce")
    methods = list(PAPER_METHODS)
    if args.format == "table":
        print(
            f"vlmvac reproduce: the paper's protocol, {', '.join(methods)} x seeds "
            f"{', '.join(map(str, args.seeds))}, {args.days} days, {args.epochs} epochs a night for every "
            f"method, student {args.student} on {args.device}; storage {args.storage}"
        )
    t0 = time.perf_counter()
    backfill(_config(args), args.days, methods, args.seeds, args.force, args.workers)
    rows = [r for r in report.load_metrics(args.storage) if r["seed"] in args.seeds]
    rows = [r for r in rows if r["method"] in methods]
    summary = report.summarize(rows, holdout=report.load_holdout(args.storage))
    if args.format == "json":
        report.render(args.storage, plots=not args.no_plots)  # per-day tables and plots on disk
        print(json.dumps(report.summary_json(summary, args.seeds)))
        return 0
    print(report.render(args.storage, plots=not args.no_plots))
    print(f"\nwall time {time.perf_counter() - t0:.0f} s")
    return 0


def cmd_pretrain(args: argparse.Namespace) -> int:
    import json

    from vlmvac.day import base_dir, ensure_base
    from vlmvac.student.pretrain import base_cost

    cfg = RunConfig.from_dict(_config(args))
    if cfg.base != "pretrained" or cfg.student != "builtin":
        print("vlmvac pretrain: only the built-in student with --base pretrained has a base")
        return 2
    path = ensure_base(cfg, progress=sys.stderr.isatty())
    print(f"base: {path}")
    print(json.dumps(base_cost(path)))
    print(f"(cached under {base_dir(cfg)}; its cost is never counted in a day's energy)")
    return 0


def cmd_day(args: argparse.Namespace) -> int:
    from flows.day import operating_day

    row = operating_day(_config(args, method=args.method, seed=args.seed), args.day)
    print(
        {
            k: row[k]
            for k in (
                "run_id",
                "day",
                "f1",
                "queries",
                "frames",
                "train_samples",
                "energy_j",
                "energy_source",
            )
        }
    )
    return 0


def cmd_cluster_eval(args: argparse.Namespace) -> int:
    import json

    from vlmvac.cluster_eval import run_cluster_eval
    from vlmvac.pool import Pool
    from vlmvac.pool.catalog import format_result

    mosaics = args.storage / "report" / f"clusters-s{args.seed}"
    res = run_cluster_eval(
        frames=args.frames,
        clusters=args.clusters,
        seed=args.seed,
        features=args.features,
        progress=args.format == "table",
        resnet50_weights=args.resnet50_weights,
        mosaic_dir=mosaics,
    )
    run_id = f"cluster-eval-s{args.seed}"
    rows = [
        {
            "run_id": run_id,
            "method": "cluster-eval",
            "seed": args.seed,
            "day": 0,
            "feature": name,
            "frames": res["frames"],
            "clusters": res["clusters"],
            **{k: m.get(k) for k in ("purity", "weighted_purity", "nmi", "ari", "seconds")},
        }
        for name, m in res["features"].items()
    ]
    Pool(args.storage).write_day("cluster_eval", run_id, 0, rows)
    if args.format == "json":
        keep = ("purity", "nmi", "ari")
        print(
            json.dumps(
                {"features": {n: {k: m[k] for k in keep} for n, m in res["features"].items()}}
            )
        )
    else:
        cols = ["feature", "purity", "weighted_purity", "nmi", "ari", "seconds"]
        print(format_result(cols, [tuple(r[c] for c in cols) for r in rows], "table"))
        print(
            f"\n{res['frames']} frames, {res['clusters']} clusters, seed {args.seed}; "
            f"stored in table cluster_eval; mosaics under {mosaics}"
        )
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    import cv2

    from vlmvac.day import load_student, run_config
    from vlmvac.frames import IMAGE_SUFFIXES
    from vlmvac.pool.images import CorruptImageError, decode_image_file
    from vlmvac.report import draw_detections
    from vlmvac.types import CLASS_NAMES

    cfg = run_config(args.storage, args.run)
    student = load_student(cfg, args.day)
    paths = (
        sorted(p for p in args.path.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if args.path.is_dir()
        else [args.path]
    )
    out_dir = args.out or args.storage / "predictions" / f"{args.run}-day-{args.day}"
    out_dir.mkdir(parents=True, exist_ok=True)
    for path in paths:
        try:
            image = decode_image_file(path)
        except CorruptImageError as e:
            print(f"{path}: skipped ({e})")
            continue
        dets = student.predict([image])[0]
        keep = dets.scores >= args.threshold
        gate = (
            "confident"
            if dets.max_score >= cfg.gate_threshold
            else "uncertain: would ask the teacher"
        )
        print(
            f"{path}: {int(keep.sum())} box(es) >= {args.threshold}, max {dets.max_score:.3f} ({gate})"
        )
        for box, score, cls in zip(dets.boxes[keep], dets.scores[keep], dets.classes[keep]):
            print(f"  {CLASS_NAMES[cls]:5s} {score:.3f}  [{', '.join(f'{v:.1f}' for v in box)}]")
        drawn = draw_detections(image, dets, args.threshold)
        cv2.imwrite(str(out_dir / f"{path.stem}.png"), cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR))
    print(f"drawn to {out_dir}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from vlmvac.export import export_buffer

    data = export_buffer(args.storage, args.run, args.day, args.out)
    print(f"wrote a YOLO dataset of {args.run} day {args.day}'s buffer: {data}")
    print(f"train it with: yolo detect train data={data} model=yolov8n.yaml")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from vlmvac import report
    from vlmvac.pool.catalog import StorageError

    try:
        print(report.render(args.storage, plots=not args.no_plots))
    except StorageError as e:
        print(f"vlmvac report: {e}", file=sys.stderr)
        return 2
    if args.html:
        from vlmvac.report_html import write_html

        print(f"HTML report: {write_html(args.storage, args.html)}")
    return 0


def cmd_sql(args: argparse.Namespace) -> int:
    from vlmvac.pool.catalog import (
        TRUNCATED_NOTE,
        ReadOnlyQueryError,
        StorageError,
        format_result,
        query_readonly,
    )

    try:
        result = query_readonly(
            args.storage, args.query, args.limit or None, args.timeout or None, args.memory_limit
        )
    except (ReadOnlyQueryError, StorageError) as e:
        print(f"vlmvac sql: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # a user's SQL error is reported, not a traceback
        print(f"vlmvac sql: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    cols, rows = result
    print(format_result(cols, rows, args.format, truncated=result.truncated))
    if result.truncated and args.format != "table":
        print(f"vlmvac sql: {len(rows)} rows, {TRUNCATED_NOTE}", file=sys.stderr)
    return 0


def _start_prefect_server(port: int) -> subprocess.Popen:
    """Start `prefect server start` on loopback and wait until it answers."""
    import urllib.request

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "prefect",
            "server",
            "start",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}/api"
    for _ in range(120):
        try:
            urllib.request.urlopen(f"{url}/health", timeout=2)
            os.environ["PREFECT_API_URL"] = url
            print(f"started a local Prefect server at {url} (UI: http://127.0.0.1:{port})")
            return proc
        except OSError:
            if proc.poll() is not None:
                raise SystemExit(
                    "prefect server start exited; run it yourself and set PREFECT_API_URL"
                ) from None
            time.sleep(1)
    proc.terminate()
    raise SystemExit("the Prefect server did not become healthy in 120 s")


def cmd_serve(args: argparse.Namespace) -> int:
    server = None
    if not os.environ.get("PREFECT_API_URL"):
        if args.no_server:
            print(
                "note: PREFECT_API_URL is not set; cron schedules only fire against a real "
                "`prefect server start` (the temporary server stores them but never runs them)."
            )
        else:
            print(
                "PREFECT_API_URL is not set: cron schedules only fire against a real Prefect server; starting one."
            )
            server = _start_prefect_server(args.port)
    from flows.day import nightly

    cfg = _config(args, method=args.method, seed=args.seed)
    print(
        f"serving deployment 'nightly/{args.name}' on cron '{args.cron}' for run {cfg['run_id']}: "
        "each firing runs the run's next unfinished day. Ctrl-C to stop."
    )
    try:
        nightly.serve(name=args.name, cron=args.cron, parameters={"config": cfg})
    finally:
        if server is not None:
            server.terminate()
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser for every subcommand."""
    p = argparse.ArgumentParser(
        prog="vlmvac",
        description="VLM-Vac: a robot vacuum's detector that learns on the job from a VLM teacher, "
        "with language-based replay. Each operating day is a Prefect flow; data lives in Parquet "
        "files under --storage, queryable with DuckDB.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n", 1)[1],
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    d = sub.add_parser(
        "demo", help="run the paper's 9-day protocol on the embedded defaults and print the table"
    )
    _add_run_options(d)
    d.add_argument("--force", action="store_true", help="redo days that already finished")
    _add_workers(d)
    d.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    d.set_defaults(func=cmd_demo, epochs=DEMO_EPOCHS)

    rp = sub.add_parser(
        "reproduce",
        help="the paper's experiment: replay, naive, cumulative x seeds, equal epochs, Table I "
        "beside the paper's numbers",
    )
    rp.add_argument(
        "--seeds",
        type=lambda s: _csv(s, int),
        default=[0, 1, 2],
        help="comma-separated seeds (default: 0,1,2)",
    )
    rp.add_argument(
        "--days", type=int, default=9, help="virtual days (default: 9, the paper's protocol)"
    )
    rp.add_argument(
        "--format",
        choices=("table", "json"),
        default="table",
        help="table, or json: the last line is one JSON object (default: table)",
    )
    rp.add_argument("--force", action="store_true", help="redo days that already finished")
    _add_workers(rp)
    rp.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    _add_run_options(rp)
    rp.set_defaults(func=cmd_reproduce)

    pt = sub.add_parser(
        "pretrain",
        help="build (or show) the built-in student's pretrained base: other floors and objects",
    )
    _add_run_options(pt)
    pt.set_defaults(func=cmd_pretrain)

    b = sub.add_parser("backfill", help="run virtual days 1..N in order for each method and seed")
    b.add_argument("--days", type=int, default=9, help="number of virtual days (default: 9)")
    b.add_argument(
        "--methods",
        type=_methods,
        default=list(PAPER_METHODS),
        help="comma-separated: replay (language k-means replay, the paper), naive (today only, "
        "warm), cumulative (everything, from scratch), random (uniform draw, same buffer size), "
        "balanced (equal per teacher-named item and floor), vision-replay (k-means on image "
        "features) (default: replay,naive,cumulative)",
    )
    b.add_argument(
        "--seeds",
        type=lambda s: _csv(s, int),
        default=[0],
        help="comma-separated seeds (default: 0)",
    )
    b.add_argument("--force", action="store_true", help="redo days that already finished")
    _add_workers(b)
    b.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    _add_run_options(b)
    b.set_defaults(func=cmd_backfill)

    o = sub.add_parser("day", help="run one operating day of one run as a Prefect flow")
    o.add_argument(
        "--day", type=int, required=True, help="the virtual day (the previous day must be done)"
    )
    o.add_argument("--method", choices=METHODS, default="replay", help="strategy (default: replay)")
    o.add_argument("--seed", type=int, default=0, help="world and model seed (default: 0)")
    _add_run_options(o)
    o.set_defaults(func=cmd_day)

    c = sub.add_parser(
        "cluster-eval",
        help="the paper's clustering study: do answer embeddings cluster experiences better than image features?",
    )
    c.add_argument(
        "--frames", type=int, default=700, help="world frames across the 3 rooms (default: 700)"
    )
    c.add_argument("--clusters", type=int, default=20, help="k-means clusters (default: 20)")
    c.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    c.add_argument(
        "--features",
        type=_csv,
        default=["language", "student", "colour"],
        help="comma-separated: language (MiniLM over the teacher's answers), student (the "
        "student's backbone), colour (OpenCV colour/texture), resnet50 (needs --resnet50-weights) "
        "(default: language,student,colour)",
    )
    c.add_argument(
        "--resnet50-weights",
        type=Path,
        default=None,
        help="a torchvision ResNet50 weights file (needs torchvision)",
    )
    c.add_argument(
        "--format",
        choices=("table", "json"),
        default="table",
        help="output format (default: table)",
    )
    _add_storage(c)
    c.set_defaults(func=cmd_cluster_eval)

    pr = sub.add_parser(
        "predict", help="run a day's student on an image or a folder; print boxes, draw PNGs"
    )
    pr.add_argument("path", type=Path, help="an image file or a folder of images")
    pr.add_argument(
        "--run", required=True, help="run id, e.g. replay-s0 (see: vlmvac sql 'SELECT * FROM runs')"
    )
    pr.add_argument("--day", type=int, required=True, help="use the student trained after this day")
    pr.add_argument(
        "--threshold",
        type=float,
        default=0.5,
        help="draw and print boxes at or above this confidence (default: 0.5)",
    )
    pr.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for the drawn PNGs (default: STORAGE/predictions/RUN-day-N)",
    )
    _add_storage(pr)
    pr.set_defaults(func=cmd_predict)

    ex = sub.add_parser("export", help="write a day's replay buffer as a dataset (YOLO format)")
    ex.add_argument("out", type=Path, help="output folder")
    ex.add_argument(
        "--format", choices=("yolo",), default="yolo", help="dataset format (default: yolo)"
    )
    ex.add_argument("--run", required=True, help="run id, e.g. replay-s0")
    ex.add_argument("--day", type=int, required=True, help="the day whose buffer to export")
    _add_storage(ex)
    ex.set_defaults(func=cmd_export)

    r = sub.add_parser("report", help="Table I, the per-day table and PNG plots from daily_metrics")
    _add_storage(r)
    r.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    r.add_argument(
        "--html",
        type=Path,
        metavar="FILE",
        help="also write one self-contained HTML page (tables, plots, forgetting, buffers)",
    )
    r.set_defaults(func=cmd_report)

    q = sub.add_parser(
        "sql", help="read-only SQL over the pool: frames, experiences, buffer, daily_metrics, runs"
    )
    q.add_argument(
        "query", help="one SELECT/WITH/DESCRIBE statement; anything that writes is refused"
    )
    _add_storage(q)
    q.add_argument(
        "--format",
        choices=("table", "csv", "json"),
        default="table",
        help="output format (default: table)",
    )
    q.add_argument(
        "--limit",
        type=int,
        default=10_000,
        help="row cap, said when it cuts (default: 10000; 0: none)",
    )
    q.add_argument(
        "--timeout",
        type=float,
        default=300.0,
        help="seconds before the query stops (default: 300; 0: none)",
    )
    q.add_argument(
        "--memory-limit", default="2GB", help="DuckDB memory limit for the query (default: 2GB)"
    )
    q.set_defaults(func=cmd_sql)

    s = sub.add_parser(
        "serve", help="serve the nightly deployment: each cron firing runs the next day of a run"
    )
    s.add_argument(
        "--cron", default="0 2 * * *", help="cron schedule (default: '0 2 * * *', 02:00 nightly)"
    )
    s.add_argument(
        "--name", default="vlmvac-nightly", help="deployment name (default: vlmvac-nightly)"
    )
    s.add_argument("--method", choices=METHODS, default="replay", help="strategy (default: replay)")
    s.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    s.add_argument(
        "--port",
        type=int,
        default=4200,
        help="port of the Prefect server started when PREFECT_API_URL is unset",
    )
    s.add_argument(
        "--no-server",
        action="store_true",
        help="do not start a Prefect server when PREFECT_API_URL is unset",
    )
    _add_run_options(s)
    s.set_defaults(func=cmd_serve)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `vlmvac` console script."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
