"""``gazegrasp push-model MODEL.npz``: send a model file to the running fusion peer (live swap, no restart).

    gazegrasp push-model S001.npz -e tcp/ROUTER:7447 --user alice [--timeout 10] [--json]

The file's bytes go to the fusion peer's queryable ``P/U/fusion/model``; the peer validates the model and swaps
it in between two ticks (see :mod:`peers.fusion`). Prints ``accepted <model_id>`` or ``refused: <reason>``
(``--json``: the peer's answer as one object). The file is checked here first
(:func:`peers.runtime.model_files.load_model`), so an unreadable file is a usage error (exit 2) before anything is
sent (``--no-check`` sends it anyway, e.g. to test the peer's refusal). Exit 0 accepted, 1 refused or no answer (no
fusion peer, or access denied: in the secure profile only the ``admin`` certificate may push models).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from peers.runtime.errors import UsageError
from peers.runtime.model_push import push
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    parser.add_argument("model", type=Path, help="model file (.npz, gazegrasp train)")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the answer")
    parser.add_argument("--no-check", action="store_true", help="send without validating the file here")
    parser.add_argument("--json", action="store_true", help="print the answer as JSON")


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.model_files import load_model

    if not args.model.is_file():
        raise UsageError(f"{args.model}: no such model file")
    if args.timeout <= 0:
        raise UsageError("--timeout must be > 0")
    if not args.no_check:
        load_model(args.model)  # an unusable file: ModelError, one line and exit 1 (the script's data-error rule)
    data = args.model.read_bytes()
    keys = keys_from_args(args)
    with open_session(ZenohOptions.from_args(args)) as session:
        answer = push(session, keys, data, args.timeout)
    if args.json:
        print(json.dumps(answer))
    elif answer.get("accepted"):
        print(f"accepted {answer.get('model_id')}")
    else:
        print(f"refused: {answer.get('reason')}", file=sys.stderr)
    return 0 if answer.get("accepted") else 1
