"""Assembling reader chunks from AEDAT4 packets.

Event columns of a chunk are allocated once (sized by the data table's event
count when it has one) and filled in place by the unpack kernel, packet after
packet; frames, IMU samples and triggers collect beside them and travel with
the chunk in which they appear in the file.
"""

from __future__ import annotations

import numpy as np

from ...events import Events, Frames, Imu, RecordingChunk, Triggers
from .._columns import POOL
from ._flatbuffers import root_error
from ._schema import DecodedFrame, unpack_event_packet
from .fastpath._info import StreamDecl

#: a chunk without events is still handed on once it holds this much frame data or this many samples
MAX_SIDE_BYTES = 64 << 20
MAX_SIDE_SAMPLES = 1 << 16


class PendingChunk:
    """The chunk being filled: event columns written in place, side streams in lists.

    Parameters
    ----------
    width, height : int
        Sensor size of the events.
    frame_decl : StreamDecl or None
        The frame stream (its size is the canvas for region-of-interest frames).
    events_hint : int or None
        Events the data table announces; columns are not made longer than that.
    max_events : int
        Events per chunk at most.
    """

    def __init__(
        self, width: int, height: int, frame_decl: StreamDecl | None, events_hint: int | None, max_events: int
    ):
        self.width, self.height = width, height
        self.max_events = max_events
        self.frame_decl = frame_decl
        self.remaining_hint = events_hint  # events the data table announces, when it does
        self.last_t = np.iinfo(np.int64).min  # time of the last event unpacked, across chunks
        self._release()
        self._reset_side()

    def _release(self) -> None:
        # columns are allocated when the next events arrive, not when a chunk is handed on:
        # the consumer still holds the previous chunk then, and two chunks are the bound
        self.t = self.x = self.y = self.p = None
        self.cap = self.k = 0
        self.next_need = 1  # events the next chunk must at least hold, when known
        self.bad = False  # a rule of the event model is broken somewhere in this chunk
        self.offsets: list[int] = []
        self.starts: list[int] = []

    def _alloc(self, need: int) -> None:
        cap = self.max_events
        if self.remaining_hint is not None:
            cap = min(cap, max(self.remaining_hint, need, 1))
        self.cap = cap
        self.t, self.x, self.y, self.p = POOL.columns(cap)
        self.k = 0
        self.offsets: list[int] = []
        self.starts: list[int] = []

    def _reset_side(self) -> None:
        self.frames: list[DecodedFrame] = []
        self.frame_bytes = 0
        self.imu: list[dict] = []
        self.triggers: list[dict] = []
        self.side_samples = 0
        self.first_offset: int | None = None

    def has_data(self) -> bool:
        return self.k > 0 or bool(self.frames or self.imu or self.triggers)

    def add_event_packet(self, buf, pos: int, done: int = 0) -> tuple[RecordingChunk | None, int, int]:
        """Unpack an EVTS packet's events from event ``done`` on, until it ends or the chunk fills.

        Returns ``(full chunk or None, events of the packet unpacked so far, events
        in the packet)``. The caller hands a full chunk on before calling again, so
        the next chunk's columns are only allocated once the consumer let go of
        the one before. Raises :class:`FlatbufferError` for a malformed packet.
        """
        if self.k and self.k == self.cap:
            return self.take(), done, -1
        if self.t is None:
            self._alloc(self.next_need)
        u8 = np.frombuffer(buf, np.uint8)
        code, where, n, m, bad, self.last_t = unpack_event_packet(
            u8, done, self.t, self.x, self.y, self.p, self.k, self.width, self.height, self.last_t
        )
        if code:
            raise root_error(buf, b"EVTS", code, where)
        if m:
            if self.first_offset is None:
                self.first_offset = pos
            self.offsets.append(pos)
            self.starts.append(self.k)
            self.bad |= bad
            self.k += m
            done += m
            if self.remaining_hint is not None:
                self.remaining_hint = max(self.remaining_hint - m, 0)
        if done < n:
            full = self.take()
            self.next_need = n - done  # size the next chunk for the rest of this packet
            return full, done, n
        return None, done, n

    def columns(self) -> RecordingChunk | None:
        """Make sure there are free event columns: ``(a full chunk to hand on first, or None)``."""
        if self.k and self.k == self.cap:
            return self.take()
        if self.t is None:
            self._alloc(self.next_need)
        return None

    def absorb_run(self, k: int, last: int, bad: bool, rec_at: np.ndarray, rec_k: np.ndarray) -> None:
        """Take over what :func:`~.fastpath._event_runs.unpack_packets` unpacked into the columns."""
        if len(rec_at):
            if self.first_offset is None:
                self.first_offset = int(rec_at[0])
            self.offsets.extend(rec_at.tolist())
            self.starts.extend(rec_k.tolist())
        if self.remaining_hint is not None:
            self.remaining_hint = max(self.remaining_hint - (k - self.k), 0)
        self.k = k
        self.last_t = last
        self.bad |= bool(bad)

    def _side_full(self) -> bool:
        return self.frame_bytes >= MAX_SIDE_BYTES or self.side_samples >= MAX_SIDE_SAMPLES

    def add_frame(self, fr: DecodedFrame, pos: int) -> list[RecordingChunk]:
        full = []
        img = fr.image
        d = self.frame_decl
        sy, sx = img.shape[:2]
        if d.width and d.height and (fr.position_x, fr.position_y, sx, sy) != (0, 0, d.width, d.height):
            # a region of interest: place it on a sensor-sized canvas so a chunk's frames stack
            fr.roi = (fr.position_x, fr.position_y, sx, sy)
            if (
                0 <= fr.position_x
                and 0 <= fr.position_y
                and fr.position_x + sx <= d.width
                and fr.position_y + sy <= d.height
            ):
                canvas = np.zeros((d.height, d.width) + img.shape[2:], img.dtype)
                canvas[fr.position_y : fr.position_y + sy, fr.position_x : fr.position_x + sx] = img
                fr.image = img = canvas
        if self.frames and (img.shape != self.frames[-1].image.shape or img.dtype != self.frames[-1].image.dtype):
            full.append(self.take())
        if self.first_offset is None:
            self.first_offset = pos
        self.frames.append(fr)
        self.frame_bytes += img.nbytes
        if self._side_full():
            full.append(self.take())
        return full

    def add_side(self, parts: list, cols: dict, pos: int) -> list[RecordingChunk]:
        """Keep one IMU or trigger packet's columns in ``parts`` (``self.imu`` or ``self.triggers``)."""
        if not len(cols["t"]):
            return []
        if self.first_offset is None:
            self.first_offset = pos
        parts.append(cols)
        self.side_samples += len(cols["t"])
        return [self.take()] if self._side_full() else []

    def take(self) -> RecordingChunk:
        k = self.k
        if self.t is None:
            events = Events.empty(self.width, self.height)
        else:
            events = Events._trusted(
                self.t[:k], self.x[:k], self.y[:k], self.p[:k], self.width, self.height
            )  # pool columns
        extra: dict = {
            "byte_offset": self.first_offset if self.first_offset is not None else 0,
            "validated": not self.bad,
            "packet_offsets": np.asarray(self.offsets, dtype=np.int64),
            "packet_starts": np.asarray(self.starts, dtype=np.int64),
        }
        frames = imu = triggers = None
        if self.frames:
            fs = self.frames
            frames = Frames(
                t=np.array([f.t for f in fs], np.int64),
                images=np.stack([f.image for f in fs]),
                exposure_us=np.array([f.exposure_us for f in fs], np.int64),
            )
            if any(f.roi is not None for f in fs):
                extra["frame_roi"] = np.array(
                    [f.roi or (0, 0, f.image.shape[1], f.image.shape[0]) for f in fs], np.int32
                )
        if self.imu:
            parts = self.imu
            imu = Imu(
                t=np.concatenate([c["t"] for c in parts]),
                accel=np.concatenate([c["accel"] for c in parts]),
                gyro=np.concatenate([c["gyro"] for c in parts]),
                temperature=np.concatenate([c["temperature"] for c in parts]),
            )
            if any("magnetometer" in c for c in parts):
                extra["imu_magnetometer"] = np.concatenate(
                    [c.get("magnetometer", np.zeros((len(c["t"]), 3), np.float32)) for c in parts]
                )
        if self.triggers:
            triggers = Triggers(
                t=np.concatenate([c["t"] for c in self.triggers]),
                kind=np.concatenate([c["kind"] for c in self.triggers]),
            )
        chunk = RecordingChunk(events=events, frames=frames, imu=imu, triggers=triggers, extra=extra)
        self._release()
        self._reset_side()
        return chunk
