"""``quadlink log info FILE`` and ``quadlink log recover FILE [--out FIXED]``: inspect and repair MCAP logs."""

from __future__ import annotations

import argparse
import json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("log", help="inspect (info) or repair (recover) an MCAP log")
    lsub = p.add_subparsers(dest="log_command", metavar="ACTION")
    pi = lsub.add_parser("info", help="topics, message counts, time span, metadata, attachments")
    pi.add_argument("file")
    pi.add_argument("--json", action="store_true", help="print one JSON object")
    pr = lsub.add_parser("recover", help="rewrite the readable part of a truncated/corrupt MCAP into a valid file")
    pr.add_argument("file")
    pr.add_argument("--out", help="output file (default FILE.recovered.mcap)")
    pr.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.log.reader import LogError

    if not getattr(args, "log_command", None):
        raise UsageError("give an action: info or recover")
    try:
        return _info(args) if args.log_command == "info" else _recover(args)
    except LogError as exc:
        raise UsageError(str(exc)) from None


def _info(args: argparse.Namespace) -> int:
    from quadlink.log.reader import LogError, LogTruncatedError, McapScanner

    sc = McapScanner(args.file)
    counts: dict[str, int] = {}
    span: dict[str, list[float]] = {}
    problem = None
    try:
        for cid, t, _d in sc.messages():
            ch = sc.contents.channels.get(cid)
            topic = ch.topic if ch else f"<channel {cid}>"
            counts[topic] = counts.get(topic, 0) + 1
            s = span.setdefault(topic, [t * 1e-9, t * 1e-9])
            s[0] = min(s[0], t * 1e-9)
            s[1] = max(s[1], t * 1e-9)
    except LogTruncatedError as exc:
        problem = str(exc)
    except LogError:
        raise
    c = sc.contents
    topics = {t: {"messages": n, "start_s": span[t][0], "end_s": span[t][1],
                  "rate_hz": (n - 1) / (span[t][1] - span[t][0]) if n > 1 and span[t][1] > span[t][0] else None}
              for t, n in sorted(counts.items())}
    out = {"file": str(args.file), "complete": c.complete and problem is None, "problem": problem,
           "library": c.library, "messages": sum(counts.values()), "topics": topics,
           "channels": len(c.channels), "schemas": len(c.schemas),
           "metadata": {k: v for k, v in c.metadata.items()}, "attachments": sorted(c.attachments)}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"file        {out['file']}  ({'complete' if out['complete'] else 'INCOMPLETE'}; {c.library})")
    if problem:
        print(f"problem     {problem}")
    print(f"messages    {out['messages']} on {len(topics)} topics")
    for t, d in topics.items():
        rate = f"{d['rate_hz']:8.1f} Hz" if d["rate_hz"] else "           "
        print(f"  {t:48s} {d['messages']:8d} {rate}  {d['start_s']:.3f}..{d['end_s']:.3f} s")
    for name, m in c.metadata.items():
        print(f"metadata    {name}: " + ", ".join(f"{k}={v[:60]}" for k, v in m.items()))
    if c.attachments:
        print("attachments " + ", ".join(f"{k} ({len(v)} B)" for k, v in c.attachments.items()))
    return 0


def _recover(args: argparse.Namespace) -> int:
    from quadlink.log.recover import recover

    r = recover(args.file, args.out)
    out = {"out": str(r.out_path), "messages": r.messages, "was_complete": r.complete,
           "damage_offset": r.damage_offset, "last_time_s": r.last_time_s, "reason": r.reason}
    if args.json:
        print(json.dumps(out))
    else:
        state = "input was already complete" if r.complete else f"input damaged at byte {r.damage_offset}"
        print(f"recovered {r.messages} messages up to t={r.last_time_s:.3f} s into {r.out_path} ({state})")
    return 0
