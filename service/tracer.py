"""The trace pages of each computation (docs/bus.md, ControllerTrace), held until the loop has
a quiet moment: a trigger never waits behind another answer's trace, and the trace keeps the
order of computation (service/daemon.py)."""
from __future__ import annotations

from ptdamp.drivers.codec import Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import TraceCommandsOut, TraceInputOut, TraceTickOut, TraceTimingOut, TraceWeightsOut

from .control.design import Trace

TICK_PAGES, ANSWER_PAGES = (0, 1, 3, 4), (0, 1, 2, 4)


class Tracer:
    def __init__(self, codec: Codec):
        self.codec = codec
        self.enabled = codec.produces("trace")  # a production bus may have no room for it
        self._outbox: list[Frame] = []

    def page(self, tr: Trace, u_cmd: float, pages, taken_in: int, answer_delay: float | None = None) -> None:
        """`taken_in`: frames the controller had taken in; `answer_delay`: from the trigger to the
        command's send, None for a tick or an answer that was not sent."""
        if not self.enabled:
            return
        page = (TraceCommandsOut(tr.u_k, tr.u_k1, u_cmd), TraceTimingOut(tr.t_star, tr.r), TraceWeightsOut(tr.weights),
                TraceTickOut(tr.t_k, tr.hold), TraceInputOut(taken_in, answer_delay))
        self._outbox.extend(self.codec.pack(page[n]) for n in pages)

    def flush(self, port) -> None:
        for frame in self._outbox:
            port.send(frame)
        self._outbox.clear()
