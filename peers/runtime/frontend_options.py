"""The front-end flags of the commands that run the front end (``fixations``, ``evaluate`` and its ``--variant``
options), and the :class:`edge.frontend.FrontEndParams` they give.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from edge.frontend import FrontEndParams
from peers.runtime.errors import UsageError


def add_frontend_arguments(parser: argparse.ArgumentParser, default=None) -> None:
    """The front-end flags (also ``gazegrasp evaluate``'s and its ``--variant`` options)."""
    parser.add_argument("--onset-rule", default=default, choices=("rest", "paper", "gated", "hodges", "tkeo"),
                        help="onset rule (default rest; paper: the paper's Bollinger rule exactly; docs/onsets.md)")
    parser.add_argument("--trigger-s", type=float, default=default,
                        help="rule rest: an onset triggers the fixation search for this long, s (default 0.5; 0: "
                             "the whole contraction)")
    parser.add_argument("--eta", type=float, default=default, help="Bollinger threshold (default 2)")
    parser.add_argument("--percentile", type=float, default=default, help="volatility percentile (default 40)")
    parser.add_argument("--history-s", type=float, default=default, help="threshold history, s (default 30)")
    parser.add_argument("--min-relative-std", type=float, default=default,
                        help="rule gated: onset also needs Bollinger std >= this x mean (default 0.05; 0: the "
                             "paper's rule); given alone it selects rule gated")
    parser.add_argument("--mains-hz", type=float, default=default, help="powerline frequency (default 50)")


def frontend_params(args: argparse.Namespace, cfg=None):
    """``cfg`` (default :class:`edge.frontend.FrontEndParams`) with the front-end flags of ``args`` applied."""
    cfg = cfg or FrontEndParams()
    if getattr(args, "eta", None) is not None:
        cfg = replace(cfg, onsets=replace(cfg.onsets, eta=args.eta))
    if getattr(args, "min_relative_std", None) is not None:  # a Bollinger-gate setting implies that rule
        rule = getattr(args, "onset_rule", None) or "gated"
        cfg = replace(cfg, onsets=replace(cfg.onsets, rule=rule, min_relative_std=args.min_relative_std))
    if getattr(args, "onset_rule", None) is not None:
        cfg = replace(cfg, onsets=replace(cfg.onsets, rule=args.onset_rule))
    if getattr(args, "trigger_s", None) is not None:
        if not args.trigger_s >= 0:
            raise UsageError(f"--trigger-s {args.trigger_s}: a duration >= 0 s")
        cfg = replace(cfg, onsets=replace(cfg.onsets, trigger_s=args.trigger_s))
    if getattr(args, "percentile", None) is not None:
        cfg = replace(cfg, fixations=replace(cfg.fixations, percentile=args.percentile))
    if getattr(args, "history_s", None) is not None:
        cfg = replace(cfg, fixations=replace(cfg.fixations, history_s=args.history_s))
    if getattr(args, "mains_hz", None) is not None:
        cfg = replace(cfg, powerline=replace(cfg.powerline, mains_hz=args.mains_hz))
    return cfg
