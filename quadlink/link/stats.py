"""Per-link statistics: packets in/out, rate per message type, loss from sequence gaps, bad frames, RTT."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class SourceStats:
    """Frames from one (sysid, compid): received, lost (sequence gaps), last sequence number."""

    received: int = 0
    lost: int = 0
    last_seq: int = -1
    duplicates: int = 0

    @property
    def loss_pct(self) -> float:
        total = self.received + self.lost
        return 100.0 * self.lost / total if total else 0.0


@dataclass
class LinkStats:
    """Counters of one link. Error counters count frames (``bad_prefix_bytes`` counts bytes).

    ``loss`` uses the MAVLink 2 sequence number per (sysid, compid): a jump from s to s' counts
    (s' - s - 1) mod 256 lost frames, as MAVProxy and QGroundControl do.
    """

    packets_received: int = 0
    packets_sent: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    bad_crc: int = 0
    bad_frames: int = 0
    bad_prefix_bytes: int = 0
    truncated: int = 0
    unknown_msgs: int = 0
    dropped_signing: int = 0
    send_failed: int = 0
    by_type: dict[str, int] = field(default_factory=dict)
    sources: dict[tuple[int, int], SourceStats] = field(default_factory=dict)
    rtt_s: float = float("nan")
    rtt_samples: int = 0
    _window_t0: float = float("nan")
    _window_counts: dict[str, int] = field(default_factory=dict)
    _rates: dict[str, float] = field(default_factory=dict)
    window_s: float = 1.0

    def count_rx(self, msg_type: str, sysid: int, compid: int, seq: int, now: float) -> None:
        self.packets_received += 1
        self.by_type[msg_type] = self.by_type.get(msg_type, 0) + 1
        src = self.sources.get((sysid, compid))
        if src is None:
            src = self.sources[(sysid, compid)] = SourceStats()
        elif seq == src.last_seq:
            src.duplicates += 1  # same sequence again (e.g. the same frame over two routes): not a loss
        elif src.last_seq >= 0:
            src.lost += (seq - src.last_seq - 1) % 256
        src.last_seq = seq
        src.received += 1
        self._tick(now)

    def _tick(self, now: float) -> None:
        if self._window_t0 != self._window_t0:  # NaN: first packet
            self._window_t0 = now
            self._window_counts = dict(self.by_type)
            return
        dt = now - self._window_t0
        if dt >= self.window_s:
            self._rates = {k: (v - self._window_counts.get(k, 0)) / dt for k, v in self.by_type.items()}
            self._window_t0 = now
            self._window_counts = dict(self.by_type)

    def rates_hz(self) -> dict[str, float]:
        """Receive rate per message type over the last completed window (~1 s)."""
        return dict(self._rates)

    @property
    def lost(self) -> int:
        return sum(s.lost for s in self.sources.values())

    @property
    def loss_pct(self) -> float:
        rx = sum(s.received for s in self.sources.values())
        return 100.0 * self.lost / (rx + self.lost) if rx + self.lost else 0.0

    @property
    def errors(self) -> int:
        """All dropped incoming frames (bad CRC, malformed, truncated, signing)."""
        return self.bad_crc + self.bad_frames + self.truncated + self.dropped_signing

    def as_dict(self) -> dict:
        return {
            "packets_received": self.packets_received, "packets_sent": self.packets_sent,
            "bytes_received": self.bytes_received, "bytes_sent": self.bytes_sent,
            "bad_crc": self.bad_crc, "bad_frames": self.bad_frames, "bad_prefix_bytes": self.bad_prefix_bytes,
            "truncated": self.truncated, "unknown_msgs": self.unknown_msgs,
            "dropped_signing": self.dropped_signing, "send_failed": self.send_failed,
            "lost": self.lost, "loss_pct": self.loss_pct,
            "rtt_s": None if self.rtt_s != self.rtt_s else self.rtt_s,  # NaN is not JSON
            "rates_hz": self.rates_hz(), "by_type": dict(self.by_type),
            "sources": {f"{s}/{c}": {"received": v.received, "lost": v.lost, "loss_pct": v.loss_pct}
                        for (s, c), v in self.sources.items()},
        }
