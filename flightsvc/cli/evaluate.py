"""``flightsvc eval``: trackers over sequences, OTB/Anti-UAV metrics, plots.

Where a sequence has absent frames (after frame 0) its row also carries the long-term absence
metrics (:class:`perception.metrics.AbsenceScores`): in the table ``Abs%`` (absent frames with no
target reported), ``Reacq`` (returns re-acquired at IoU >= 0.3 within 10 frames, of all returns)
and ``FalseRe`` (false re-acquisitions: a box reported again after none, with IoU < 0.1); in
``--json`` the counts and rates. The MEAN row pools the counts over the tracker's sequences.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence as SequenceABC
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flightsvc.cli._args import positive_int, tracker_spec
from flightsvc.service.config import DEFAULT_TRACKER

if TYPE_CHECKING:
    from perception.metrics import AbsenceScores

log = logging.getLogger("flightsvc")

Metrics = dict[str, float | int | None]


def _absence_cells(m: Metrics) -> str:
    if "absent_frames" not in m:
        return f" {'-':>5} {'-':>7} {'-':>7}"
    rate = m["absence_rate"]
    pct = f"{100.0 * rate:5.1f}" if isinstance(rate, float) else f"{'-':>5}"
    reacq = f"{m['reacquired']}/{m['returns']}" if m["returns"] else "-"
    return f" {pct} {reacq:>7} {m['false_reacquisitions']!s:>7}"


def _format_table(rows: list[tuple[str, str, Metrics]]) -> str:
    absence = any("absent_frames" in m for _, _, m in rows)
    ws = max([28, *(len(seq) for seq, _, _ in rows)])
    wt = max([13, *(len(trk) for _, trk, _ in rows)])
    head = f"{'sequence':<{ws}} {'tracker':<{wt}} {'AUC':>6} {'P@20':>6} {'SR0.5':>6} {'AntiUAV':>8}"
    if absence:
        head += f" {'Abs%':>5} {'Reacq':>7} {'FalseRe':>7}"
    head += f" {'fps':>7}"
    lines = [head, "-" * len(head)]
    for seq, trk, m in rows:
        line = (f"{seq:<{ws}} {trk:<{wt}} {m['auc']:6.3f} {m['precision_20']:6.3f} "
                f"{m['success_rate']:6.3f} {m['antiuav_acc']:8.3f}")
        if absence:
            line += _absence_cells(m)
        lines.append(f"{line} {m['fps']:7.1f}")
    return "\n".join(lines)


def _absence_dict(a: AbsenceScores | None) -> Metrics:
    """The absence columns of one row: counts, and rates (``None`` where undefined)."""
    if a is None or a.absent_frames == 0:
        return {}
    return {
        "absent_frames": a.absent_frames, "absent_no_box": a.absent_no_box,
        "absence_rate": a.absence_rate,
        "returns": a.returns, "reacquired": a.reacquired,
        "reacquisition_rate": a.reacquisition_rate if a.returns else None,
        "reacquisition_events": a.reacquisition_events,
        "false_reacquisitions": a.false_reacquisitions,
    }


def starts_count(text: str) -> int:
    """``--starts``: 1 to :data:`~flightsvc.lab.evaluation.MAX_STARTS` runs per sequence."""
    from flightsvc.lab.evaluation import MAX_STARTS

    value = positive_int(text)
    if value > MAX_STARTS:
        raise argparse.ArgumentTypeError(f"at most {MAX_STARTS} starts (the first box and OTB's "
                                         f"{MAX_STARTS - 1} perturbations), got {value}")
    return value


def evaluate(seq_paths: SequenceABC[str | Path], trackers: SequenceABC[str],
              out_dir: Path | None, progress: bool, plots_dir: Path | None = None,
              threads: int = 1, starts: int = 1) -> dict[str, object]:
    """Score each tracker on each sequence (``starts`` > 1: that many runs per sequence, from the
    first box and its OTB spatial-robustness perturbations, scores averaged per sequence;
    predictions, plots and absence counts come from the unperturbed run)."""
    import cv2
    import numpy as np
    import torch
    from tqdm import tqdm

    from flightsvc.io.sequence import discover_sequences
    from flightsvc.lab.evaluation import (
        SequenceRun,
        best_of,
        paired_difference,
        run_tracker,
        write_plots,
        write_predictions,
    )
    from flightsvc.trackers import make_tracker
    from perception.metrics import SequenceScores, mean_scores, sum_absence_scores

    # One core by default, as on the companion computer: the fps column then means what it says,
    # and two evals side by side on a 2-core machine do not oversubscribe it (which made the
    # fusion tracker ~20x slower).
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    seqs = discover_sequences(seq_paths)
    rows: list[tuple[str, str, Metrics]] = []
    per_tracker: dict[str, list[SequenceScores]] = {t: [] for t in trackers}
    fps: dict[str, list[float]] = {t: [] for t in trackers}
    runs: dict[str, list[SequenceRun]] = {t: [] for t in trackers}
    total = sum(len(s) for s in seqs) * len(trackers) * starts
    with tqdm(total=total, desc="eval", unit="frame", disable=not progress) as bar:
        for seq in seqs:
            for name in trackers:
                tries = [run_tracker(seq, make_tracker(name), progress=bar.update, start=k)
                         for k in range(starts)]
                run = tries[0]
                scores = run.scores if starts == 1 else mean_scores([r.scores for r in tries])
                if out_dir is not None:
                    write_predictions(out_dir / name / f"{seq.name}.txt", run.boxes)
                speed = float(np.mean([r.fps for r in tries]))
                m: Metrics = {**_scores_dict(scores), **_absence_dict(run.absence), "fps": speed}
                rows.append((seq.name, name, m))
                per_tracker[name].append(scores)
                fps[name].append(speed)
                runs[name].append(run)
    for name in trackers:
        mean = _scores_dict(mean_scores(per_tracker[name]))
        pooled = sum_absence_scores([r.absence for r in runs[name] if r.absence is not None])
        rows.append(("MEAN", name, {**mean, **_absence_dict(pooled),
                                    "fps": float(np.mean(fps[name]))}))
    print(_format_table(rows))
    paired: list[dict[str, object]] = []
    best_json: dict[str, object] | None = None
    if len(seqs) > 1 and len(trackers) > 1:
        ref = trackers[0]
        for name in trackers[1:]:
            d = paired_difference([sc.auc for sc in per_tracker[ref]], [sc.auc for sc in per_tracker[name]])
            paired.append({"tracker": name, "reference": ref, "metric": "auc", "mean": d.mean,
                           "se": d.se, "n": d.n, "better": d.better, "worse": d.worse,
                           "ci95_bootstrap": list(d.ci95)})
            print(f"AUC {name} - {ref}: {d.mean:+.3f} ± {d.se:.3f} (standard error over {d.n} "
                  f"sequences; bootstrap 95 % [{d.ci95[0]:+.3f}, {d.ci95[1]:+.3f}]; "
                  f"better on {d.better}, worse on {d.worse})")
        best = best_of({t: [sc.auc for sc in per_tracker[t]] for t in trackers})
        best_json = {"metric": "auc", "mean": best.mean, "wins": best.wins}
        wins = ", ".join(f"{t} {n}" for t, n in best.wins.items())
        print(f"AUC best tracker per sequence, chosen with hindsight: {best.mean:.3f} (best on: {wins})")
    if plots_dir is not None:
        label = ", ".join(Path(p).name for p in seq_paths)
        succ, prec = write_plots(runs, plots_dir, title=label if len(label) <= 40 else label[:37] + "...")
        print(f"plots → {succ}, {prec}")
    return {"rows": [{"sequence": s, "tracker": t, **m} for s, t, m in rows], "paired": paired,
            "best_of": best_json}


def _scores_dict(scores: object) -> Metrics:
    keys = ("auc", "precision_20", "norm_precision", "success_rate", "antiuav_acc")
    return {k: float(getattr(scores, k)) for k in keys}


def _cmd_eval(args: argparse.Namespace) -> int:
    from flightsvc.trackers import with_enhance

    trackers = [with_enhance(t, args.enhance) for t in args.tracker or [DEFAULT_TRACKER]]
    result = evaluate(args.seq_dirs, trackers, Path(args.out) if args.out else None,
                       progress=not args.quiet, plots_dir=Path(args.plots) if args.plots else None,
                       threads=args.threads, starts=args.starts)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


def _cmd_eval_enhance(args: argparse.Namespace) -> int:
    from flightsvc.lab.enhance_quality import run_quality, spec_subset, summary
    from flightsvc.trackers import shipped_enhancer
    from sim import suite_specs

    specs = spec_subset(suite_specs(args.suite)[:args.max_sequences], args.frames)
    net = shipped_enhancer()
    if net is None:
        log.warning("no shipped enhancer weights: the unet variants are skipped")
    out = Path(args.out) if args.out else None
    rows = run_quality(specs, net, out, progress=None if args.quiet else log.info)
    table = summary(rows)
    window = sum(r.window_frames for r in rows)
    anchor = sum(r.anchor_frames for r in rows)
    print(f"{args.suite}: {window + anchor} repaired search regions ({window} from the window, {anchor} "
          "from the anchor), scored against the well-exposed rendering")
    print(f"{'variant':<14} {'PSNR dB':>8} {'SSIM':>7}")
    for name, m in table.items():
        print(f"{name:<14} {m['psnr_db']:8.2f} {m['ssim']:7.3f}")
    if out is not None:
        print(f"worst frame per sequence → {out}/<sequence>.png")
    if args.json:
        per_seq = [{"sequence": r.sequence, "window_frames": r.window_frames,
                    "anchor_frames": r.anchor_frames,
                    **{f"psnr_{k}": float(sum(v) / len(v)) for k, v in r.psnr.items()},
                    **{f"ssim_{k}": float(sum(v) / len(v)) for k, v in r.ssim.items()}} for r in rows]
        Path(args.json).write_text(json.dumps({"suite": args.suite, "summary": table, "sequences": per_seq},
                                              indent=2) + "\n", encoding="utf-8")
    return 0


def _cmd_eval_loss(args: argparse.Namespace) -> int:
    import torch

    from flightsvc.io.sequence import discover_sequences
    from flightsvc.lab.loss_moment import CAUSES, plot_loss, report, trace_run
    from flightsvc.trackers import make_tracker

    torch.set_num_threads(1)
    out = Path(args.out) if args.out else None
    counts: dict[str, dict[str, int]] = {}
    rows: list[dict[str, object]] = []
    print(f"{'sequence':<24} {'tracker':<28} {'lost at':>8} {'cause':<7} {'size':>5} {'aspect':>6} "
          f"{'coast':>5} {'err-10':>6}")
    for seq in discover_sequences(args.seq_dirs):
        for name in args.tracker or [DEFAULT_TRACKER]:
            trace = trace_run(seq, make_tracker(name), name)
            loss = report(trace)
            where = f"{loss.frame}/{len(seq)}" if loss.frame is not None else "-"
            print(f"{seq.name:<24} {name:<28} {where:>8} {loss.cause or 'held':<7} {loss.size_ratio:5.2f} "
                  f"{loss.aspect_ratio:6.2f} {loss.coast_fraction:5.2f} {loss.centre_error_before:6.1f}")
            tally = counts.setdefault(name, dict.fromkeys((*CAUSES, "held"), 0))
            tally[loss.cause or "held"] += 1
            rows.append({"sequence": seq.name, "tracker": name, "frame": loss.frame, "frames": len(seq),
                         "cause": loss.cause, "size_ratio": loss.size_ratio,
                         "aspect_ratio": loss.aspect_ratio, "coast_fraction": loss.coast_fraction,
                         "centre_error_before": loss.centre_error_before})
            if out is not None:
                plot_loss(seq, trace, loss, out / name / f"{seq.name}.png")
    for name, tally in counts.items():
        print(f"{name}: " + ", ".join(f"{c} {n}" for c, n in tally.items()))
    if out is not None:
        print(f"pictures → {out}/<tracker>/<sequence>.png")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "causes": counts}, indent=2) + "\n",
                                   encoding="utf-8")
    return 0


def add_parser(sub: Any) -> None:
    """Adds the ``eval``, ``eval-loss`` and ``eval-enhance`` commands to the top-level subparsers."""
    ev = sub.add_parser("eval", help="run trackers over sequences and print OTB/Anti-UAV metrics")
    ev.add_argument("seq_dirs", nargs="+", metavar="SEQ_DIR",
                    help="sequence dirs/videos in any supported layout, or parents holding many")
    ev.add_argument("--tracker", action="append", type=tracker_spec, metavar="TRACKER",
                    help=f"tracker to run (repeatable; default {DEFAULT_TRACKER}): fusion, fusion-star, "
                         "frames, events, a *-random variant, or OpenCV's csrt, kcf (with its failure test) "
                         "and kcf-paper (KCF as published: a box every frame); "
                         "NAME:group.key=value,... sets options of the groups dcf, "
                         "net, fusion, scale, box, enhance, longterm, e.g. "
                         "fusion:dcf.interp=0.02,longterm.enabled=false "
                         "(`flightsvc config show --tracker NAME` lists them all)")
    ev.add_argument("--enhance", choices=["off", "classical", "unet"],
                    help="search-region enhancement (seed A) for every fusion tracker that does not set "
                         "enhance.method itself (OpenCV baselines run as they are); default: each "
                         "tracker's own setting")
    ev.add_argument("--starts", type=starts_count, default=1,
                    help="runs per sequence: from the first box and then K-1 of OTB's spatial-robustness "
                         "perturbations of it (shifts of 10 %% of the box, scales 0.8-1.2), scores "
                         "averaged per sequence (default 1: one-pass evaluation)")
    ev.add_argument("--out", help="write DIR/<tracker>/<sequence>.txt predictions")
    ev.add_argument("--json", help="write the metrics table as JSON")
    ev.add_argument("--plots", help="write OTB-style success.png and precision.png to DIR")
    ev.add_argument("--threads", type=positive_int, default=1,
                    help="intra-op threads for torch and OpenCV (default 1, one core as on the aircraft)")
    ev.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    ev.set_defaults(func=_cmd_eval)
    el = sub.add_parser("eval-loss", help="where and why a tracker loses the target: the moment of loss, "
                                          "its cause (window, scale, coast, jump, drift) and a picture")
    el.add_argument("seq_dirs", nargs="+", metavar="SEQ_DIR", help="sequences with ground truth")
    el.add_argument("--tracker", action="append", type=tracker_spec, metavar="TRACKER",
                    help=f"tracker to run (repeatable; default {DEFAULT_TRACKER}), as for eval")
    el.add_argument("--out", help="write DIR/<tracker>/<sequence>.png: frames before and at the loss, "
                                  "the response map, IoU / size / PSR over time")
    el.add_argument("--json", help="write the table as JSON")
    el.set_defaults(func=_cmd_eval_loss)
    eq = sub.add_parser("eval-enhance", help="image quality of the search-region enhancement against the "
                                             "simulator's well-exposed rendering (PSNR, SSIM, worst frames)")
    eq.add_argument("--suite", default="hdr-dev", help="simulated suite to render (default hdr-dev)")
    eq.add_argument("--max-sequences", dest="max_sequences", type=positive_int, help="only the first N")
    eq.add_argument("--frames", type=positive_int, help="only the first N frames of each sequence")
    eq.add_argument("--out", help="write the worst repaired frame of each sequence as DIR/<sequence>.png")
    eq.add_argument("--json", help="write the table and per-sequence figures as JSON")
    eq.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    eq.set_defaults(func=_cmd_eval_enhance)
