"""Run an iterator one step ahead in a worker thread.

Reading and decompressing a packet (file read, LZ4/Zstandard) release the GIL,
so a worker that does them while the caller decodes the previous packets
overlaps the two. Items travel in batches (a queue hand-over costs tens of
microseconds, a packet's decoding only a few), and at most ``depth`` batches
wait, so memory stays bounded. An exception in the worker is re-raised in the
caller after the items produced before it; closing the returned generator
stops the worker.
"""

from __future__ import annotations

import queue
import threading
from typing import Callable, Iterator, TypeVar

T = TypeVar("T")

_END = object()


class _Failure:
    def __init__(self, exc: BaseException):
        self.exc = exc


def prefetch(
    items: Iterator[T], size: Callable[[T], int], *, batch_bytes: int = 4 << 20, depth: int = 2
) -> Iterator[T]:
    """Yield ``items`` in order while a worker thread produces the next ones.

    Parameters
    ----------
    items : iterator
        Produced in the worker thread (it must not need the caller's thread).
    size : callable
        Bytes an item holds; a batch is handed over once it holds ``batch_bytes``.
    depth : int
        Batches that may wait for the caller.
    """
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(x) -> bool:
        while not stop.is_set():
            try:
                q.put(x, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        batch: list = []
        n = 0
        try:
            for it in items:
                batch.append(it)
                n += size(it)
                if n >= batch_bytes:
                    if not put(batch):
                        return
                    batch, n = [], 0
            if put(batch):
                put(_END)
        except BaseException as e:  # handed to the caller, raised there in order
            if put(batch):
                put(_Failure(e))
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    worker = threading.Thread(target=work, name="evsort-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            got = q.get()
            if got is _END:
                return
            if isinstance(got, _Failure):
                raise got.exc
            yield from got
    finally:
        stop.set()
        while True:  # unblock a worker waiting to put
            try:
                q.get_nowait()
            except queue.Empty:
                break
        worker.join()


def ordered_map(
    fn: Callable,
    items: Iterator,
    size: Callable[[object], int],
    *,
    workers: int,
    batch_bytes: int = 1 << 20,
    depth: int | None = None,
) -> Iterator:
    """``fn(item)`` for every item, in order, computed by ``workers`` threads.

    Items are grouped into batches of about ``batch_bytes`` (one task each, so
    that small packets do not drown in hand-over costs); at most ``depth``
    batches are in flight. An exception from ``fn`` is raised after the results
    of all items before it. Closing the generator cancels the pending batches.
    """
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    depth = depth or 2 * workers

    def run(batch: list) -> list:
        out = []
        for it in batch:
            try:
                out.append((True, fn(it)))
            except Exception as e:  # noqa: BLE001  (re-raised in order by the caller)
                out.append((False, e))
                break
        return out

    def drain(fut):
        for ok, value in fut.result():
            if not ok:
                raise value
            yield value

    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="evsort-decode")
    pending: deque = deque()
    try:
        batch: list = []
        n = 0
        for it in items:
            batch.append(it)
            n += size(it)
            if n >= batch_bytes:
                pending.append(pool.submit(run, batch))
                batch, n = [], 0
                if len(pending) >= depth:
                    yield from drain(pending.popleft())
        if batch:
            pending.append(pool.submit(run, batch))
        while pending:
            yield from drain(pending.popleft())
    finally:
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
