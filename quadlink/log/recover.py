"""Rebuild a valid MCAP from a truncated or partly corrupt one (a run killed with SIGKILL, a full disk).

The data section is read record by record (``reader.McapScanner``) until the first truncated or
corrupt record; every schema, channel, metadata record, attachment and message before it is
rewritten, in the same order and with the same log times, into a new file with a summary and footer.
A chunk is all-or-nothing: the writer closes one at least every ``flush_interval_s``, so a kill loses
at most about that much.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Schema

from quadlink.log.reader import LogContents, LogError, LogTruncatedError, McapScanner
from quadlink.log.writer import McapLogger, _Chan


@dataclass
class RecoverResult:
    out_path: Path
    messages: int
    complete: bool  # the input was already a complete file
    damage_offset: int | None
    reason: str
    last_time_s: float


def recover(path: str | Path, out: str | Path | None = None) -> RecoverResult:
    """Rewrite what is readable of ``path`` into ``out`` (default ``<stem>.recovered.mcap``)."""
    path = Path(path)
    out_path = Path(out) if out else path.with_name(path.stem + ".recovered.mcap")
    if out_path.resolve() == path.resolve():
        raise LogError("recover: --out must differ from the input file")
    sc = McapScanner(path)
    msgs: list[tuple[int, int, bytes]] = []
    damage, reason = None, "file was complete"
    try:
        for m in sc.messages():
            msgs.append(m)
    except LogTruncatedError as exc:
        damage, reason = exc.good_offset, str(exc).split(": ", 1)[-1]
    c: LogContents = sc.contents
    if not c.channels and not msgs:
        raise LogError(f"{path}: nothing recoverable (no channel record before byte {sc.good_offset})")
    meta = dict(c.metadata.get("quadlink", {}))
    meta["recovered_from"] = str(path)
    meta["recover_reason"] = reason
    lg = McapLogger(out_path, metadata=meta, attachments=c.attachments or None, tf=False, fsync=False,
                     start_message=False)
    try:
        for name, m in c.metadata.items():
            if name != "quadlink":
                lg.add_metadata(name, m)
        # copy schemas/channels with their original ids mapped onto new ones
        smap: dict[int, int] = {}
        with lg._lock:
            for sid, s in sorted(c.schemas.items()):
                key = f"{s.name}#{sid}"
                nid = len(lg._schemas) + 1
                rec = Schema(id=nid, name=s.name, encoding=s.encoding, data=s.data)
                lg._schema_recs.append(rec)
                rec.write(lg._rb)
                lg._emit()
                lg._schemas[key] = nid
                smap[sid] = nid
        cmap = {}
        for cid, ch in sorted(c.channels.items()):
            existing = lg._topics.get(ch.topic)
            if existing is not None and ch.topic == "/log":
                cmap[cid] = existing
                continue
            with lg._lock:
                nid = len(lg._chan_recs) + 1
                rec = Channel(id=nid, topic=ch.topic, message_encoding=ch.message_encoding,
                              schema_id=smap.get(ch.schema_id, 0), metadata=ch.metadata)
                lg._chan_recs.append(rec)
                rec.write(lg._rb)
                lg._emit()
                newch = _Chan(nid, ch.topic)
                lg._topics[f"{ch.topic}#{cid}"] = newch
            cmap[cid] = newch
        last_t = 0
        n = 0
        with lg._lock:
            for cid, t, data in msgs:
                ch = cmap.get(cid)
                if ch is None:
                    continue
                lg._add(ch, t, data)
                last_t = max(last_t, t)
                n += 1
    finally:
        lg.close()
    return RecoverResult(out_path, n, damage is None, damage, reason, last_t * 1e-9)
