"""What each `vlmvac` command does once its options are parsed: call the library, print."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from vlmvac.config import PAPER_METHODS
from vlmvac.storage import is_remote, no_space

from .commands_pool import print_report
from .terminal import runs_progress


def cmd_backfill(args: argparse.Namespace) -> int:
    """vlmvac backfill: days 1..N of every method and seed, then the report."""

    from .backfill import backfill

    cfg, t0 = args.config, time.perf_counter()
    total = len(args.methods) * len(args.seeds) * cfg.days
    _base_first(args)
    with runs_progress(total, getattr(args, "progress", False), not args.no_plots) as progress:
        run = (cfg.days, args.methods, args.seeds, args.force, args.workers)
        rows = backfill(cfg.to_dict(), *run, progress=progress)
    print_report(cfg.storage, not args.no_plots)
    print(f"\nwall time {time.perf_counter() - t0:.0f} s")
    return _not_done(rows)


def cmd_fleet(args: argparse.Namespace) -> int:
    """vlmvac fleet: robots x methods x days on Dask, then the report."""
    from vlmvac.pipeline.runs import fleet_runs

    from .fleet import fleet
    from .terminal import fleet_progress

    cfg, t0 = args.config, time.perf_counter()
    _base_first(args)
    runs = fleet_runs(cfg.to_dict(), args.robots, args.methods)
    robots = {r.run_id: r.robot_id for r in runs}
    bars = getattr(args, "progress", False)
    with fleet_progress(robots, cfg.days, bars, not args.no_plots) as progress:
        rows = fleet(
            cfg.to_dict(),
            args.robots,
            cfg.days,
            args.methods,
            args.force,
            args.workers,
            args.dask_address,
            args.day_flows,
            progress,
        )
    print_report(cfg.storage, not args.no_plots)
    where = args.dask_address or f"{args.workers} local Dask worker(s)"
    print(f"\nfleet: {args.robots} robot(s) x {cfg.days} day(s) on {where}; {len(rows)} day(s) ran")
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    return _not_done(rows)


def _base_first(args: argparse.Namespace) -> None:
    """Build the shared pretrained base before the runs' progress bar starts, with its own bar
    on a terminal: the first run of a storage spends minutes here."""
    from vlmvac.student import ensure_base

    ensure_base(args.config, progress=getattr(args, "progress", False), log=_stderr)


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr)


def _not_done(rows: list[dict]) -> int:
    """1 (with one line each on stderr) when a day ran with failed teacher requests, else 0."""
    bad = [r for r in rows if r.get("failed")]
    for r in bad:
        print(
            f"vlmvac: {r['run_id']} day {r['day']}: {r['failed']} teacher request(s) failed; "
            "the day is not done, run it again to ask them",
            file=sys.stderr,
        )
    return 1 if bad else 0


def cmd_demo(args: argparse.Namespace) -> int:
    """vlmvac demo: the paper's 9-day protocol on a small budget, then Table I."""
    args.methods, args.seeds = list(PAPER_METHODS), [0]
    print(
        f"vlmvac demo: the paper's protocol (9 virtual days x {', '.join(PAPER_METHODS)}) on the "
        f"synthetic world with a smaller budget, {args.epochs} epochs a night for every method "
        f"(the paper: 100; `vlmvac reproduce` runs the full one); storage {args.config.storage}"
    )
    return cmd_backfill(args)


# Methods whose training set does not depend on the buffer size: a sweep runs them once.
UNBUFFERED = ("naive", "cumulative")


def cmd_reproduce(args: argparse.Namespace) -> int:
    """vlmvac reproduce: the paper's experiment, Table I beside the paper's numbers (in the
    large world also the paired comparison, F1 per size and floor, and a buffer-size sweep)."""
    import json

    from vlmvac.analysis import report
    from vlmvac.analysis.reproduce import reproduce_results
    from vlmvac.pipeline.backends import report_traits

    from .backfill import backfill, sweep_run

    cfg, methods = args.config, list(args.methods)
    sizes = args.buffer_sizes or [cfg.buffer_size]
    main_size = cfg.buffer_size if cfg.buffer_size in sizes else sizes[0]
    base = {**cfg.to_dict(), "buffer_size": main_size}
    sweep = {b: [m for m in methods if m not in UNBUFFERED] for b in sizes if b != main_size}
    if args.format == "table":
        print(
            f"vlmvac reproduce: the paper's protocol in the {cfg.world} world, "
            f"{', '.join(methods)} x seeds {', '.join(map(str, args.seeds))}, {cfg.days} days, "
            f"{cfg.epochs} epochs a night for every method, buffer {main_size}"
            + (f" (sweep: {', '.join(map(str, sizes))})" if sweep else "")
            + f", student {cfg.student} on {cfg.yolo.device}; storage {cfg.storage}"
        )
    t0 = time.perf_counter()
    _base_first(args)
    total = (len(methods) + sum(map(len, sweep.values()))) * len(args.seeds) * cfg.days
    with runs_progress(total, getattr(args, "progress", False), not args.no_plots) as progress:
        run = (args.seeds, args.force, args.workers)
        ran = backfill(base, cfg.days, methods, *run, progress=progress)
        for b, ms in sweep.items():
            c = {**base, "buffer_size": b}
            ran += backfill(c, cfg.days, ms, *run, f"-b{b}", progress)
    runs = [sweep_run(base, m, s) for s in args.seeds for m in methods]
    swept = {
        b: [sweep_run(base, m, s, f"-b{b}") for s in args.seeds for m in ms]
        for b, ms in sweep.items()
    }
    table, extra = reproduce_results(
        cfg, runs, swept, plots=not args.no_plots, traits=report_traits
    )
    if args.format == "json":
        report.render(cfg.storage, plots=not args.no_plots)  # per-day tables and plots on disk
        print(json.dumps({**table.to_json(args.seeds), **extra}))
        return _not_done(ran)
    print_report(cfg.storage, not args.no_plots)
    for label, comp in (
        ("days " + "-".join(map(str, table.window)), extra),
        ("revisit days", extra.get("revisit", {})),
    ):
        for p in comp.get("paired", {}).values():
            print(f"{label}: {p['words']}")
    if "buffer_plot" in extra:
        print(f"buffer sizes: {extra['buffer_plot']}")
    print(f"\nwall time {time.perf_counter() - t0:.0f} s")
    return _not_done(ran)


def cmd_pretrain(args: argparse.Namespace) -> int:
    """vlmvac pretrain: build (or show) the student's pretrained base (built-in or YOLOv8n)."""
    import json

    from vlmvac.student import base_dir, ensure_base
    from vlmvac.student.pretrain import base_cost

    cfg = args.config
    if cfg.base != "pretrained":
        print("vlmvac pretrain: only --base pretrained has a base to build")
        return 2
    if cfg.student_weights:
        print("vlmvac pretrain: --student-weights is the base itself (a new 2-class head on it)")
        return 2
    path = ensure_base(cfg, progress=sys.stderr.isatty())
    print(f"base: {path}")
    print(json.dumps(base_cost(path)))
    print(f"(cached under {base_dir(cfg)}; its cost is never counted in a day's energy)")
    return 0


def cmd_day(args: argparse.Namespace) -> int:
    """vlmvac day: one operating day of one run as a Prefect flow."""
    from .day import day_flow
    from .progress import Progress

    _base_first(args)
    bars = Progress(bars=getattr(args, "progress", False))  # the teacher's and the fit's
    row = day_flow(args.config.to_dict(), args.day, progress=bars)
    keys = ("run_id", "day", "f1", "queries", "failed", "frames", "train_samples", "energy_j")
    print({k: row[k] for k in (*keys, "energy_source")})
    return _not_done([row])


def cmd_cluster_eval(args: argparse.Namespace) -> int:
    """vlmvac cluster-eval: the clustering study, printed and stored in the pool."""
    import json

    from vlmvac.analysis.cluster_eval import run_cluster_eval, store_cluster_eval
    from vlmvac.pool import format_result

    if "resnet50" in args.features and args.resnet50_weights is None:
        args.parser.error("argument --features: resnet50 needs --resnet50-weights FILE")
    # drawings go beside the pool locally, to ./report for object storage
    local = Path("report") if is_remote(args.storage) else args.storage / "report"
    mosaics = local / f"clusters-s{args.seed}"
    res = run_cluster_eval(
        frames=args.frames,
        clusters=args.clusters,
        seed=args.seed,
        features=args.features,
        progress=args.format == "table",
        resnet50_weights=args.resnet50_weights,
        mosaic_dir=mosaics,
        teacher_profile=args.teacher_profile,
        teacher_error_scale=args.teacher_error_scale,
    )
    rows = store_cluster_eval(args.storage, args.seed, res)
    if args.format == "json":
        keep = ("purity", "nmi", "ari")
        features = {n: {k: m[k] for k in keep} for n, m in res["features"].items()}
        print(json.dumps({"features": features, "teacher": res["teacher"]}))
        return 0
    cols = ["feature", "purity", "weighted_purity", "nmi", "ari", "seconds"]
    print(format_result(cols, [tuple(r[c] for c in cols) for r in rows], "table"))
    t = res["teacher"]
    print(
        f"\n{res['frames']} frames, {res['clusters']} clusters, seed {args.seed}; teacher profile "
        f"{t['profile']} x{t['error_scale']:g} (*_oracle rows: the same feature under the oracle "
        f"teacher, a ceiling); stored in table cluster_eval; mosaics under {mosaics}"
    )
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    """vlmvac predict: a day's student on image files, boxes printed and drawn."""
    from vlmvac.pipeline.runs import run_config
    from vlmvac.printable import escape_controls
    from vlmvac.student import load_student
    from vlmvac.tools.predict import image_files, predict_files
    from vlmvac.types import CLASS_NAMES

    cfg = run_config(args.storage, args.run)
    student = load_student(cfg, args.day)
    local = Path("predictions") if is_remote(args.storage) else args.storage / "predictions"
    out_dir = args.out or local / f"{args.run}-day-{args.day}"
    predicted = skipped = 0
    try:
        for p in predict_files(student, image_files(args.path), out_dir, args.threshold):
            if p.detections is None:
                print(escape_controls(f"{p.path}: skipped ({p.error})"))
                skipped += 1
                continue
            predicted += 1
            dets = p.detections
            keep = dets.scores >= args.threshold
            confident = dets.max_score >= cfg.gate_threshold
            gate = "confident" if confident else "uncertain: would ask the teacher"
            n = int(keep.sum())
            print(
                f"{escape_controls(str(p.path))}: {n} box(es) >= {args.threshold}, max {dets.max_score:.3f} ({gate})"
            )
            for box, score, cls in zip(dets.boxes[keep], dets.scores[keep], dets.classes[keep]):
                print(
                    f"  {CLASS_NAMES[cls]:5s} {score:.3f}  [{', '.join(f'{v:.1f}' for v in box)}]"
                )
    except OSError as e:  # unreadable images are skipped above: this is the drawings' folder
        if no_space(e):
            raise
        said = f"cannot draw to {out_dir}: {e.strerror or e}"
        print(f"vlmvac predict: {escape_controls(said)}", file=sys.stderr)
        return 1
    if not predicted:
        print(
            f"vlmvac predict: nothing predicted: no readable image under {args.path} "
            f"({skipped} skipped)",
            file=sys.stderr,
        )
        return 1
    print(f"drawn to {out_dir}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """vlmvac export: a day's replay buffer as a YOLO dataset."""
    from vlmvac.tools.export import buffer_training_set, export_yolo

    frame_ids, images, labels = buffer_training_set(args.storage, args.run, args.day)
    try:
        data = export_yolo(images, labels, args.out, stems=frame_ids)
    except OSError as e:
        if no_space(e):
            raise
        from vlmvac.printable import escape_controls

        said = f"cannot write the dataset to {args.out}: {e.strerror or e}"
        print(f"vlmvac export: {escape_controls(said)}", file=sys.stderr)
        return 1
    print(f"wrote a YOLO dataset of {args.run} day {args.day}'s buffer: {data}")
    print(f"train it with: yolo detect train data={data} model=yolov8n.yaml")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """vlmvac serve: the nightly deployment on a cron schedule."""
    from .serve import serve_nightly

    serve_nightly(
        args.config,
        args.name,
        args.cron,
        args.port,
        start_server=not args.no_server,
        html=args.html,
        last_day=args.last_day,
    )
    return 0


def cmd_deploy(args: argparse.Namespace) -> int:
    """vlmvac deploy: the nightly deployments of one or more robots on a Prefect work pool."""
    from vlmvac.config import DEFAULT_ROBOT
    from vlmvac.pipeline.runs import RunConfigChanged
    from vlmvac.pipeline.runs import robot_ids as fleet_ids

    from .deploy import (
        NoServer,
        api_url,
        deploy_nightly,
        deployment_parameters,
        ensure_work_pool,
        robot_configs,
    )
    from .options import check_unchanged
    from .throttle import TEACHER_LIMIT, ensure_teacher_limit

    cfg = args.config
    if args.robots is not None:
        if cfg.robot_id != DEFAULT_ROBOT:
            args.parser.error("argument --robots: not with --robot-id (one or the other)")
        if args.run_id:
            args.parser.error("argument --run-id: not with --robots (each robot names its run)")
        configs = robot_configs(cfg, fleet_ids(args.robots))
    else:
        configs = [cfg]
    try:
        for run in configs:
            check_unchanged(run)
    except RunConfigChanged as e:
        args.parser.error(str(e))
    try:
        url = api_url()
    except NoServer as e:
        print(f"vlmvac deploy: {e}", file=sys.stderr)
        return 2
    from prefect.deployments.runner import DeploymentApplyError
    from prefect.exceptions import PrefectHTTPStatusError

    print(f"Prefect API: {url}")
    from vlmvac.student import ensure_base

    # built here once, into the storage every worker reads, rather than by each worker's first
    # night (its build lock holds only on one machine)
    for base in dict.fromkeys(ensure_base(run, progress=sys.stderr.isatty()) for run in configs):
        if base is not None:
            print(f"pretrained base: {base}")
    until = f" up to day {args.last_day}" if args.last_day else ""
    try:
        print(ensure_work_pool(args.pool))
        if cfg.teacher_fleet_limit:
            print(ensure_teacher_limit(cfg.teacher_fleet_limit, update=True))
        for name, deployment_id in deploy_nightly(configs, args.pool, args.cron, args.last_day):
            print(f"deployment {name} ({deployment_id}) on cron '{args.cron}' (UTC)")
    except (DeploymentApplyError, PrefectHTTPStatusError) as e:  # the server refused
        print(
            f"vlmvac deploy: the Prefect server refused: {str(e).splitlines()[0]}", file=sys.stderr
        )
        return 1
    print(
        f"\n{len(configs)} robot(s), run(s) {', '.join(c.run_id for c in configs)}; each firing "
        f"runs the run's next unfinished day{until}. Start workers on any machine with vlmvac "
        f"installed and the storage {deployment_parameters(configs[0])['storage']} reachable:\n"
        f"  PREFECT_API_URL={url} prefect worker start --pool {args.pool}\n"
        f"Run a night now: prefect deployment run nightly/{configs[0].robot_id}"
    )
    if cfg.teacher_fleet_limit:
        print(f"Change the fleet's teacher limit: prefect gcl update {TEACHER_LIMIT} --limit N")
    return 0
