"""`tas detect` and `tas fit-model`: offline detection on a file of observations.

``tas fit-model TRAIN.jsonl -o MODEL`` counts the training transitions into a model file
(``detection.pipeline``). ``tas detect FILE.jsonl`` turns every agent's samples into a policy on its
visited states (the paper's eq. (3)), solves the joint IRL program on the transition model
(from ``--model`` or estimated from FILE itself) and flags agents whose distance to R_0 exceeds
the threshold (default: the automatic rule; ``--eps`` / ``--contamination`` override it).
``--json`` prints the contract's result object and nothing else on stdout, every agent with its
explanation (``detection.explain``); ``--plot FILE.png`` writes the scores and R_0 as a figure
(``detection.figures``; matplotlib only then).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

from detection.pipeline import PRIORS, ModelFileError, PipelineConfig
from observations.formats import RECORDED_FORMATS
from tas.importing import add_recording_options, import_options, read_labels

DISC_OPTIONS = {
    "speed_cuts": ("speed_cuts_mps", "ego speed cuts [m/s] (default none; the paper's: 27,31)"),
    "dv_cuts": ("dv_cuts_mps", "relative speed (leader - ego) cuts [m/s] (default -4,4)"),
    "headway_cuts": (
        "headway_cuts_s",
        "time headway cuts [s] (default 0.75,1,1.5,2,3,4.5,6; the top bin is free driving)",
    ),
    "gap_cuts": ("gap_cuts_m", "distance gap cuts [m] instead of headway (the paper's: 50,100)"),
    "accel_cuts": ("accel_cuts_mps2", "acceleration cuts [m/s^2] (default -0.5,0.5)"),
}


def _cuts(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def _add_pipeline_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "discretisation and sampling (ignored by detect when --model is given)"
    )
    for opt, (_, help_) in DISC_OPTIONS.items():
        g.add_argument("--" + opt.replace("_", "-"), type=_cuts, default=None, help=help_)
    g.add_argument(
        "--max-step",
        type=float,
        default=None,
        help="a longer time step [s] splits a trajectory (default 2.0)",
    )
    g.add_argument(
        "--sample-period",
        type=float,
        default=None,
        help="subsample every agent to this period [s] (default: every sample)",
    )
    g.add_argument(
        "--prior",
        choices=PRIORS,
        default=None,
        help="transition rows of (state, action) pairs never seen (default uniform)",
    )
    g.add_argument("--alpha", type=float, default=None, help="additive smoothing of counts")
    g.add_argument(
        "--min-state-samples",
        type=int,
        default=None,
        help="an agent's state counts as visited from this many samples on",
    )


def add_parsers(sub: Any) -> None:
    """Register `tas detect` and `tas fit-model`."""
    from solver import JointIRLDetector

    d: argparse.ArgumentParser = sub.add_parser(
        "detect",
        help="offline detection on a .jsonl file of observations",
        description="Learn R_0 and every agent's reward from FILE and flag anomalous agents.",
    )
    d.add_argument(
        "file", metavar="PATH", help="observations, one JSON object per line, or a recording"
    )
    d.add_argument(
        "--format",
        choices=("jsonl", *RECORDED_FORMATS),
        default="jsonl",
        help="what PATH holds: jsonl (default) or a recording read through its importer "
        "(fcd, highd, ngsim; see tas import)",
    )
    d.add_argument(
        "--labels",
        default=None,
        metavar="FILE.json",
        help="ground truth (agent_id -> anomalous) to score the flags against; a recording's "
        "own labels (--anomalous-vtype, a label column) are used when this is not given",
    )
    d.add_argument("--model", default=None, help="transition model from `tas fit-model`")
    thr = d.add_mutually_exclusive_group()
    thr.add_argument(
        "--eps", type=float, default=None, help="flag agents whose measure (regret) > eps"
    )
    thr.add_argument(
        "--contamination", type=float, default=None, help="flag this fraction of agents (0..0.5)"
    )
    d.add_argument("--milp", action="store_true", help="solve the exact MILP instead of the LP")
    d.add_argument("--json", action="store_true", help="print the contract's JSON result only")
    d.add_argument(
        "--plot",
        default=None,
        metavar="FILE.png",
        help="also write a figure: scores with the threshold, R_0 over the state grid "
        "(needs matplotlib, the experiments extra)",
    )
    d.add_argument("--gamma", type=float, default=None, help="discount factor")
    d.add_argument("--lam", type=float, default=None, help="weight of the distance term")
    d.add_argument(
        "--min-transitions",
        type=int,
        default=None,
        help="agents with fewer transitions are not scored",
    )
    d.add_argument("--time-limit", type=float, default=60.0, help="solver time limit [s]")
    d.add_argument(
        "--score",
        choices=("chi2", "regret", "distance"),
        default=None,
        help="detection measure: the robust chi-square of the driver's short headways while "
        "following and how often it accelerates or brakes (chi2, the default), the regret under "
        "R_0 of where a driver dwells and what it does there, on the paper's 27 states (regret), "
        "or the paper's d(R_0, R_i)",
    )
    d.add_argument(
        "--dwell-weight",
        type=float,
        default=None,
        metavar="W",
        help="weight of the majority-dwelling term "
        f"(default {JointIRLDetector().dwell_weight:g}; 0 turns it off)",
    )
    d.add_argument(
        "--paper",
        action="store_true",
        help="the paper's states (27), model and measure: no action costs, distance, margin "
        "0.001, no dwelling term (solver.PAPER)",
    )
    d.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="solve the decomposition's subproblems on a Ray cluster: local, auto or host:port "
        "(programs of 100 blocks or more decompose; needs the ray extra)",
    )
    _add_pipeline_options(d)
    add_recording_options(d)
    d.set_defaults(func=run_detect)

    f: argparse.ArgumentParser = sub.add_parser(
        "fit-model",
        help="estimate the transition model from training observations",
        description="Count (state, action, next state) transitions of FILE into a model file.",
    )
    f.add_argument("file", metavar="FILE.jsonl", help="training observations")
    f.add_argument("-o", "--out", required=True, metavar="MODEL", help="model file to write")
    _add_pipeline_options(f)
    f.set_defaults(func=run_fit_model)


def config_from_args(
    args: argparse.Namespace, base: PipelineConfig | None = None
) -> PipelineConfig:
    """The pipeline configuration: ``base`` (default: project defaults) overridden by options."""
    from detection.defaults import DEFAULT_PIPELINE

    base = base or DEFAULT_PIPELINE
    disc_kw: dict[str, Any] = {}
    for opt, (fld, _) in DISC_OPTIONS.items():
        if getattr(args, opt, None) is not None:
            disc_kw[fld] = getattr(args, opt)
    if getattr(args, "max_step", None) is not None:
        disc_kw["max_step_s"] = args.max_step
    if "gap_cuts_m" in disc_kw:
        disc_kw["gap_mode"] = "distance"
    elif "headway_cuts_s" in disc_kw:
        disc_kw["gap_mode"] = "headway"
    disc = dataclasses.replace(base.disc, **disc_kw)

    def pick(name: str, default: Any) -> Any:
        v = getattr(args, name, None)
        return default if v is None else v

    return PipelineConfig(
        disc,
        pick("sample_period", base.sample_period_s),
        pick("min_transitions", base.min_transitions),
        pick("min_state_samples", base.min_state_samples),
        pick("prior", base.prior),
        pick("alpha", base.alpha),
    )


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Send file descriptor 1 to stderr meanwhile, so no library output can reach stdout."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _fail(cmd: str, msg: str) -> int:
    print(f"tas {cmd}: error: {msg}", file=sys.stderr)
    return 2


def run_fit_model(args: argparse.Namespace) -> int:
    from detection.pipeline import fit_model, save_model
    from detection.tracks import ObservationFileError, read_tracks

    try:
        cfg = config_from_args(args)
        tracks = read_tracks(args.file)
        model = fit_model(tracks, cfg)
        save_model(model, args.out)
    except FileNotFoundError as e:
        return _fail("fit-model", f"{e.filename}: no such file")
    except (ObservationFileError, ValueError, OSError) as e:
        return _fail("fit-model", str(e))
    print(
        f"{args.out}: {model.n_transitions} transitions of {model.n_agents} agents "
        f"({cfg.disc.n_states} states, {cfg.disc.n_actions} actions)",
        file=sys.stderr,
    )
    return 0


def _detector_overrides(args: argparse.Namespace) -> dict[str, Any]:
    from detection.defaults import detector_choices

    kw: dict[str, Any] = {"time_limit_s": args.time_limit}
    if args.milp:
        kw["milp"] = True
    if args.gamma is not None:
        kw["gamma"] = args.gamma
    if args.lam is not None:
        kw["lam"] = args.lam
    if args.dwell_weight is not None:
        kw["dwell_weight"] = args.dwell_weight
    return detector_choices(
        score=args.score, eps=args.eps, contamination=args.contamination, paper=args.paper, **kw
    )


def run_detect(args: argparse.Namespace) -> int:
    from detection.defaults import pipeline_for, with_default_filters
    from detection.pipeline import fit_model, load_model
    from detection.result import detect_tracks, human_table, label_line, label_scores, result_object
    from detection.tracks import ObservationFileError, read_tracks
    from observations.recorded import RecordingError
    from service.solving.cluster import ClusterError, is_cluster_lost
    from solver import SolveFailedError

    t0 = time.perf_counter()
    if args.plot is not None:  # fail before the solve, not after it
        from detection.figures import require_matplotlib

        try:
            require_matplotlib()
        except ImportError as e:
            return _fail("detect", f"--plot: {e}")
    try:
        if args.model is not None:
            model = load_model(args.model)
            # the discretisation, sampling and prior come from the model file
            cfg = config_from_args(args, with_default_filters(model.cfg))
            if cfg.disc != model.cfg.disc or cfg.sample_period_s != model.cfg.sample_period_s:
                return _fail(
                    "detect",
                    "discretisation/sampling options conflict with --model "
                    f"{args.model}; they come from the model file",
                )
            model = replace(model, cfg=cfg)  # --prior/--alpha may override the file's
        else:
            cfg = config_from_args(args, pipeline_for(args.score, paper=args.paper))
        labels = read_labels(args.labels) if args.labels else {}
        recorded: dict[str, bool] = {}
        tracks = read_tracks(args.file, args.format, import_options(args), recorded)
        labels = labels or recorded
        if args.model is None:
            model = fit_model(tracks, cfg)
        with _stdout_to_stderr() if args.json else contextlib.nullcontext():
            overrides = _detector_overrides(args)  # --paper: the paper's, the options on top
            if args.ray is not None:
                from service.solving.cluster import connect

                overrides["placement"] = connect(args.ray)
            det = detect_tracks(tracks, model, cfg, overrides)
    except FileNotFoundError as e:
        return _fail("detect", f"{e.filename}: no such file")
    except (ObservationFileError, ModelFileError, RecordingError) as e:
        return _fail("detect", str(e))
    except SolveFailedError as e:
        return _fail("detect", f"the solver returned no usable solution ({e.solve.status})")
    except (ValueError, OSError, ClusterError) as e:
        return _fail("detect", str(e))
    except RuntimeError as e:  # a cluster lost during the solve (solver.ray_batches)
        if not is_cluster_lost(e):
            raise
        return _fail("detect", str(e))
    if args.plot is not None:
        from detection.figures import plot_result

        try:
            plot_result(det, args.plot)
        except OSError as e:
            return _fail("detect", f"--plot: {e}")
        print(f"{args.plot}: figure written", file=sys.stderr)
    scores = label_scores(det, labels) if labels else None
    if args.json:
        print(json.dumps({**result_object(det), **({"labels": scores} if scores else {})}))
    else:
        print(human_table(det))
        if scores is not None:
            print(label_line(scores))
        print(f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0
