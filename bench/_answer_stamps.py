"""Run the service with every answer's path stamped, for bench/answer_trace.py:

    python bench/_answer_stamps.py OUT.json -m ptdamp.cli run --config FILE

Wraps, in this process only, the steps of the daemon's answer (the frame's receive, its decode,
the controller's answer (its update up to the command), the pack, the send, what follows the send) and the loop's other work
(the filter's steps, the trace's sends, the ticks, the other frames' decodes, the warm-up of
the answer path before each wait, the garbage collector's runs), each stamped on
the bus clock, and writes them to OUT.json when the service exits. No hook in the service: a
wrapper costs about a microsecond a call, small beside the steps it times.
"""
import atexit
import gc
import json
import runpy
import sys
import time
from collections import deque

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.codec import Codec
from ptdamp.drivers.messages import Trigger
from ptdamp.service import daemon, inputs

answers: list[dict] = []
busy: deque = deque(maxlen=64)  # (what, began, ended) of the loop's recent work other than answering
current: dict = {}  # the stamps of the answer under way


def stamped(fn, key):
    """fn, with the instant it returned kept under `key` while an answer is under way."""
    def wrapper(*args, **kwargs):
        out = fn(*args, **kwargs)
        if current:
            current.setdefault(key, time.time())
        return out
    return wrapper


def timed(fn, what):
    """fn, with its span kept as the loop's other work (outside an answer)."""
    def wrapper(*args, **kwargs):
        began = time.time()
        try:
            return fn(*args, **kwargs)
        finally:
            if not current:
                busy.append((what, began, time.time()))
    return wrapper


def on_frame(original):
    def wrapper(self, frame):
        if frame.arbitration_id != self.codec.frame_id("crank_trigger"):
            return timed(original, "other frames' decode")(self, frame)
        began = time.time()
        current.update(arrived=frame.timestamp, turned=self.port.recv_began + self.offset, entered=began)
        try:
            return original(self, frame)
        finally:
            current["returned"] = time.time()
            if "sent" in current:
                lo, hi = current["arrived"], max(current["arrived"], current["turned"])
                current["busy_with"] = {w: max(0.0, min(e, hi) - max(b, lo)) for w, b, e in busy
                                        if min(e, hi) > max(b, lo)}
                answers.append(dict(current))
            current.clear()
    return wrapper


def collections(phase: str, info: dict, began=[0.0]) -> None:  # noqa: B006 (the start's stamp, kept between calls)
    """The garbage collector's runs, as the loop's other work (gc.callbacks)."""
    if phase == "start":
        began[0] = time.time()
    elif not current:
        busy.append((f"a collection of generation {info['generation']}", began[0], time.time()))


def main() -> None:
    out, flag, module, *args = sys.argv[1:]
    gc.callbacks.append(collections)
    assert flag == "-m", "usage: _answer_stamps.py OUT.json -m MODULE ARGS..."
    D = daemon.Daemon
    D.on_frame = on_frame(D.on_frame)
    for name, what in (("_take_in", "filter steps"), ("tick", "tick")):
        setattr(D, name, timed(getattr(D, name), what))
    daemon.Tracer.flush = timed(daemon.Tracer.flush, "trace sends")
    original_decode = Codec.decode

    def decode(self, frame):
        got = original_decode(self, frame)
        if current and isinstance(got, Trigger):
            current.setdefault("decoded", time.time())
        return got
    Codec.decode = decode
    # the warm-up's steps each (Daemon.rehearse): a frame that comes in between two is taken at once
    Codec.rehearse_decode = timed(Codec.rehearse_decode, "the warm-up")
    Codec.rehearse_pack = timed(Codec.rehearse_pack, "the warm-up")
    inputs.answer_for = timed(stamped(inputs.answer_for, "computed"), "the warm-up")  # an answer's, or the warm-up's
    Codec.pack = stamped(Codec.pack, "packed")
    original_send = BusPort.send

    def send(self, frame):
        ok = original_send(self, frame)
        if current and "sent" not in current:
            current.update(sent=self.last_send_at, send_returned=time.time())
        return ok
    BusPort.send = send
    atexit.register(lambda: open(out, "w").write(json.dumps(answers)))
    sys.argv = [module, *args]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
