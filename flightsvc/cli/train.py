"""``flightsvc train``: reproduce the shipped weights."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flightsvc.cli._args import positive_int, seed_sets

if TYPE_CHECKING:
    pass

log = logging.getLogger("flightsvc")


def _train_defaults() -> Any:
    from flightsvc.lab.train import TrainConfig

    return TrainConfig()


def _box_train_defaults() -> Any:
    from flightsvc.lab.train_box import BoxTrainConfig

    return BoxTrainConfig()


def _shipped_box_weights_name() -> str:
    from flightsvc.trackers import SHIPPED_BOX_WEIGHTS

    return SHIPPED_BOX_WEIGHTS


def _verifier_train_defaults() -> Any:
    from flightsvc.lab.train_verifier import VerifierTrainConfig

    return VerifierTrainConfig()


def _shipped_verifier_weights_name() -> str:
    from flightsvc.trackers import SHIPPED_VERIFIER_WEIGHTS

    return SHIPPED_VERIFIER_WEIGHTS


def _shipped_weights_name() -> str:
    from flightsvc.trackers import SHIPPED_WEIGHTS

    return SHIPPED_WEIGHTS


def _cmd_train_tracker(args: argparse.Namespace) -> int:
    import dataclasses

    from flightsvc.lab.train import TrainConfig, train_tracker

    try:
        cfg = dataclasses.replace(
            TrainConfig(), feature_window=args.feature_window, search_centre=args.search_centre,
            train_branches=args.train_branches, bias=args.bias, real=tuple(args.real or ()),
            sim=args.sim, init=args.init, lr_start=args.lr, lr_end=args.lr / 100.0)
    except ValueError as exc:
        raise SystemExit(f"flightsvc train tracker: {exc}") from None
    if args.crop is not None:
        cfg = dataclasses.replace(cfg, crop_px=args.crop)
    if args.max_sequences is not None:
        cfg = dataclasses.replace(cfg, max_sequences=args.max_sequences)
    out = Path(args.out)
    command = (f"flightsvc train tracker --steps {args.steps} --seed {args.seed} "
               f"--minutes {args.minutes:g} --out {args.out}"
               + (f" --crop {args.crop}" if args.crop is not None else "")
               + (f" --max-sequences {args.max_sequences}" if args.max_sequences is not None else "")
               + (" --feature-window" if args.feature_window else " --no-feature-window")
               + f" --search-centre {args.search_centre} --train-branches {args.train_branches}"
               + (" --bias" if args.bias else " --no-bias")
               + "".join(f" --real {d}" for d in cfg.real) + ("" if cfg.sim else " --no-sim")
               + (f" --init {cfg.init}" if cfg.init else "")
               + (f" --lr {cfg.lr_start:g}" if cfg.lr_start != TrainConfig().lr_start else ""))
    t0 = time.perf_counter()
    result = train_tracker(out, minutes=args.minutes, steps=args.steps, seed=args.seed, config=cfg,
                           command=command, show_progress=not args.quiet,
                           bank_cache=Path(args.bank_cache) if args.bank_cache else None)
    prov = result.provenance
    print(f"trained {prov['steps_done']} steps on {prov['triplets']} triplets "
          f"({len(prov['data_sequences'])} sequences); loss "
          f"{prov['loss_first']:.3f} -> {prov['loss_last_window']:.3f}; "
          f"{time.perf_counter() - t0:.0f} s → {out} ({len(result.weights)} bytes)")
    return 0


def _cmd_train_boxnet(args: argparse.Namespace) -> int:
    from flightsvc.lab.train import write_weights
    from flightsvc.lab.train_box import BoxTrainConfig, train_box_net

    try:
        cfg = BoxTrainConfig(steps=args.steps, seed=args.seed, seed_sets=args.seed_sets,
                             max_sequences=args.max_sequences, workers=args.workers,
                             real=tuple(args.real or ()), real_fraction=args.real_fraction)
    except ValueError as exc:
        raise SystemExit(f"flightsvc train boxnet: {exc}") from None
    command = (f"flightsvc train boxnet --steps {args.steps} --seed {args.seed} --seed-sets {args.seed_sets}"
               + (f" --max-sequences {args.max_sequences}" if args.max_sequences is not None else "")
               + "".join(f" --real {d}" for d in cfg.real)
               + (f" --real-fraction {cfg.real_fraction}" if cfg.real else "")
               + f" --out {args.out}")
    t0 = time.perf_counter()
    net, prov = train_box_net(cfg, command=command,
                              progress=None if args.quiet else print)
    out = Path(args.out)
    write_weights(out, net, prov)
    err, zero = prov["validation_abs_error"], prov["validation_abs_error_zero_prediction"]
    print(f"trained {args.steps} steps on {len(prov['sequences']) - len(prov['validation_sequences'])} "
          f"sequences; validation |log size error| w {err['log_w']:.3f} h {err['log_h']:.3f} "
          f"(predicting no change: {zero['log_w']:.3f} {zero['log_h']:.3f}); "
          f"{time.perf_counter() - t0:.0f} s → {out}")
    return 0


def _cmd_train_verifier(args: argparse.Namespace) -> int:
    from flightsvc.lab.train import write_weights_bytes
    from flightsvc.lab.train_verifier import VerifierTrainConfig, train_verifier
    from perception.tracking.longterm.verifier_net import dumps_verifier

    cfg = VerifierTrainConfig(steps=args.steps, seed=args.seed, seed_sets=args.seed_sets,
                              val_sequences=args.val_sequences, max_sequences=args.max_sequences,
                              workers=args.workers, minutes=args.minutes)
    command = (f"flightsvc train verifier --steps {args.steps} --seed {args.seed} "
               f"--seed-sets {args.seed_sets} --val-sequences {args.val_sequences}"
               + (f" --max-sequences {args.max_sequences}" if args.max_sequences is not None else "")
               + (f" --heldout {args.heldout}" if args.heldout is not None else "")
               + f" --minutes {args.minutes:g} --out {args.out}")
    t0 = time.perf_counter()
    net, prov = train_verifier(cfg, command=command, heldout=args.heldout, show_progress=not args.quiet,
                               bank_cache=Path(args.bank_cache) if args.bank_cache else None,
                               progress=None if args.quiet else log.info)
    out = Path(args.out)
    data = dumps_verifier(net, prov)
    write_weights_bytes(out, data)
    metrics = prov["metrics"]
    print(f"trained {prov['steps_done']} steps on {sum(prov['clips'].values())} clips "
          f"({len(prov['sequences'])} {prov['data_suite']} sequences); threshold {metrics['threshold']:.3f}")
    tables = [("validation", metrics["validation"])]
    if "heldout" in metrics:
        tables.append((f"held out ({metrics['heldout_suite']})", metrics["heldout"]))
    for title, table in tables:
        print(f"{title}: verifier  AUC target/hard  AUC target/absent  threshold  TPR  TNR hard  bal. acc.")
        for name, row in table.items():
            print(f"  {name:<17} {row['auc_hard']:.3f}  {row['auc_absent']:.3f}  {row['threshold']:.3f}  "
                  f"{row['tpr']:.3f}  {row['tnr_hard']:.3f}  {row['balanced_accuracy_hard']:.3f}")
    print(f"{time.perf_counter() - t0:.0f} s → {out} ({len(data)} bytes)")
    return 0


def _cmd_train_enhancer(args: argparse.Namespace) -> int:
    from flightsvc.lab.train import write_weights_bytes
    from flightsvc.lab.train_enhancer import EnhancerTrainConfig, train_enhancer
    from perception.enhance.unet import dumps_enhancer

    cfg = EnhancerTrainConfig(steps=args.steps, seed=args.seed, seed_sets=args.seed_sets,
                              max_sequences=args.max_sequences, minutes=args.minutes)
    command = (f"flightsvc train enhancer --steps {args.steps} --seed {args.seed} "
               f"--seed-sets {args.seed_sets}"
               + (f" --max-sequences {args.max_sequences}" if args.max_sequences is not None else "")
               + f" --minutes {args.minutes:g} --out {args.out}")
    t0 = time.perf_counter()
    net, prov = train_enhancer(cfg, command=command, progress=None if args.quiet else log.info)
    out = Path(args.out)
    data = dumps_enhancer(net, prov)
    write_weights_bytes(out, data)
    n, p = prov["samples"], prov["validation_psnr_db"]
    print(f"trained {prov['steps_done']} steps on {n['train']} samples ({n['train_natural']} natural); "
          f"validation PSNR on {p['samples']:.0f} degraded crops: none {p['none']:.2f} dB, classical "
          f"{p['classical']:.2f} dB, unet {p['unet']:.2f} dB; {time.perf_counter() - t0:.0f} s → {out} "
          f"({len(data)} bytes)")
    return 0


def add_parser(sub: Any) -> None:
    """Adds the ``train`` command group to the top-level subparsers."""
    train = sub.add_parser("train", help="train models")
    train_sub = train.add_subparsers(dest="train_command", required=True, metavar="MODEL")
    t_trk = train_sub.add_parser("tracker", help="UDT training of the fusion net on hdr-train (one thread)")
    defaults = _train_defaults()
    t_trk.add_argument("--minutes", type=float, default=60.0, help="hard time cap (default 60)")
    t_trk.add_argument("--steps", type=int, default=defaults.steps,
                       help=f"SGD steps (default {defaults.steps})")
    t_trk.add_argument("--seed", type=int, default=0)
    t_trk.add_argument("--out", default=f"perception/tracking/weights/{_shipped_weights_name()}",
                       help="weights file to write (default: the shipped file)")
    t_trk.add_argument("--crop", type=int, help="training crop in px (default 64, the tracker's)")
    t_trk.add_argument("--max-sequences", dest="max_sequences", type=int,
                       help="only the first N hdr-train sequences (smoke runs)")
    t_trk.add_argument("--feature-window", dest="feature_window", action=argparse.BooleanOptionalAction,
                       default=defaults.feature_window,
                       help="cosine-window the features in training as in tracking (default on)")
    t_trk.add_argument("--search-centre", dest="search_centre", choices=["own", "template"],
                       default=defaults.search_centre,
                       help="centre search crops where the template was (template, as UDT; default) "
                            "or on each frame's own box (own)")
    t_trk.add_argument("--train-branches", dest="train_branches", choices=["all", "events", "frames"],
                       default=defaults.train_branches,
                       help="train only the event branch, keeping the frame branch and decoder at the "
                            "random init (events, default), only the frame encoder and skip (frames), "
                            "or every branch (all)")
    t_trk.add_argument("--real", action="append", metavar="DIR",
                       help="labelled real sequences to take triplets from too (repeatable; e.g. "
                            "../shared/data/real/train; evaluation-only folders are refused)")
    t_trk.add_argument("--sim", action=argparse.BooleanOptionalAction, default=True,
                       help="take triplets from hdr-train as well (default on; --no-sim: real only)")
    t_trk.add_argument("--init", metavar="FILE", help="start from these weights (default: the random init)")
    t_trk.add_argument("--lr", type=float, default=defaults.lr_start,
                       help=f"first learning rate, falling log-linearly to a hundredth of it "
                            f"(default {defaults.lr_start:g})")
    t_trk.add_argument("--bias", dest="bias", action=argparse.BooleanOptionalAction, default=defaults.bias,
                       help="conv biases (default off: no events in, no features out)")
    t_trk.add_argument("--bank-cache", dest="bank_cache",
                       help="npz cache of the rendered crop bank (reused when the settings match)")
    t_trk.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    t_trk.set_defaults(func=_cmd_train_tracker)
    box_defaults = _box_train_defaults()
    t_box = train_sub.add_parser(
        "boxnet", help="supervised training of the box-size net on hdr-train frames (one thread)")
    t_box.add_argument("--steps", type=positive_int, default=box_defaults.steps,
                       help=f"Adam steps (default {box_defaults.steps})")
    t_box.add_argument("--seed", type=int, default=0)
    t_box.add_argument("--seed-sets", dest="seed_sets", type=seed_sets, default=box_defaults.seed_sets,
                       help="hdr-train seed sets to render, the last held out "
                            f"(default {box_defaults.seed_sets})")
    t_box.add_argument("--max-sequences", dest="max_sequences", type=positive_int,
                       help="only the first N hdr-train scenarios per seed set (smoke runs)")
    t_box.add_argument("--workers", type=positive_int, default=box_defaults.workers,
                       help=f"rendering processes (default {box_defaults.workers}; the result does not "
                            "depend on it)")
    t_box.add_argument("--out", default=f"perception/tracking/weights/{_shipped_box_weights_name()}",
                       help="weights file to write (default: the shipped file)")
    t_box.add_argument("--real", action="append", metavar="DIR",
                       help="labelled real sequences to train on as well (repeatable; e.g. "
                            "../shared/data/real/train; evaluation-only folders are refused)")
    t_box.add_argument("--real-fraction", dest="real_fraction", type=float,
                       default=box_defaults.real_fraction,
                       help="share of each batch from the real sequences "
                            f"(default {box_defaults.real_fraction})")
    t_box.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    t_box.set_defaults(func=_cmd_train_boxnet)
    ver = _verifier_train_defaults()
    t_ver = train_sub.add_parser(
        "verifier", help="target/background training of the long-term layer's dual-input verifier on "
                         "hdr-train clips with events (one torch thread)")
    t_ver.add_argument("--steps", type=positive_int, default=ver.steps,
                       help=f"AdamW steps (default {ver.steps})")
    t_ver.add_argument("--seed", type=int, default=0)
    t_ver.add_argument("--seed-sets", dest="seed_sets", type=seed_sets, default=ver.seed_sets,
                       help=f"hdr-train seed sets to render, the last held out (default {ver.seed_sets})")
    t_ver.add_argument("--val-sequences", dest="val_sequences", type=positive_int, default=ver.val_sequences,
                       help="scenarios of the last seed set used for validation and the threshold "
                            f"(default {ver.val_sequences})")
    t_ver.add_argument("--max-sequences", dest="max_sequences", type=positive_int,
                       help="only the first N hdr-train scenarios per seed set (smoke runs)")
    t_ver.add_argument("--heldout", metavar="SUITE",
                       help="after training, report the verifiers on this evaluation suite (e.g. hdr-dev) "
                            "at the validation thresholds; stored in the provenance, never used to choose")
    t_ver.add_argument("--workers", type=positive_int, default=ver.workers,
                       help=f"rendering processes (default {ver.workers}; the result does not depend on it)")
    t_ver.add_argument("--minutes", type=float, default=ver.minutes,
                       help=f"time cap on the optimisation (default {ver.minutes:g})")
    t_ver.add_argument("--out", default=f"perception/tracking/weights/{_shipped_verifier_weights_name()}",
                       help="weights file to write (default: the shipped file)")
    t_ver.add_argument("--bank-cache", dest="bank_cache",
                       help="npz cache of the rendered clips (reused when the data settings match)")
    t_ver.add_argument("-q", "--quiet", action="store_true", help="no progress bar or lines")
    t_ver.set_defaults(func=_cmd_train_verifier)
    t_enh = train_sub.add_parser(
        "enhancer", help="unsupervised training of seed A's enhancement U-Net on hdr-train search regions "
                         "(one torch thread)")
    t_enh.add_argument("--steps", type=positive_int, default=1500, help="Adam steps (default 1500)")
    t_enh.add_argument("--seed", type=int, default=0)
    t_enh.add_argument("--seed-sets", dest="seed_sets", type=seed_sets, default=3,
                       help="hdr-train seed sets to render, the last held out (default 3)")
    t_enh.add_argument("--max-sequences", dest="max_sequences", type=positive_int,
                       help="only the first N hdr-train scenarios per seed set (smoke runs)")
    t_enh.add_argument("--minutes", type=float, default=25.0,
                       help="time cap on the optimisation (default 25)")
    t_enh.add_argument("--out", default="perception/tracking/weights/enhancer_v1.npz",
                       help="weights file to write (default: the shipped file)")
    t_enh.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    t_enh.set_defaults(func=_cmd_train_enhancer)
