"""The trace pages of each computation (docs/bus.md, ControllerTrace), held until the loop has
a quiet moment: a trigger never waits behind another answer's trace, and the trace keeps the
order of computation (service/daemon.py). They are held as values and packed when they are
sent: four encodes a computation, which beside an answer or a tick would delay the triggers
queued behind it (docs/results.md, "The answer path, step by step")."""
from __future__ import annotations

from typing import Callable

from ptdamp.drivers.codec import Codec
from ptdamp.drivers.messages import TraceCommandsOut, TraceInputOut, TraceTickOut, TraceTimingOut, TraceWeightsOut

from .control.design import Trace
from .counts import Counts, guarded

TICK_PAGES, ANSWER_PAGES = (0, 1, 3, 4), (0, 1, 2, 4)


class Tracer:
    def __init__(self, codec: Codec, counts: Counts):
        self.codec, self.counts = codec, counts
        self.enabled = codec.produces("trace")  # a production bus may have no room for it
        self._outbox: list[tuple] = []  # the pages of each computation, in the order computed

    def page(self, tr: Trace, u_cmd: float, pages, taken_in: int, answer_delay: float | None = None) -> None:
        """`taken_in`: frames the controller had taken in; `answer_delay`: from the trigger to the
        command's send, None for a tick or an answer that was not sent."""
        if not self.enabled:
            return
        page = (TraceCommandsOut(tr.u_k, tr.u_k1, u_cmd), TraceTimingOut(tr.t_star, tr.r), TraceWeightsOut(tr.weights),
                TraceTickOut(tr.t_k, tr.hold), TraceInputOut(taken_in, answer_delay))
        self._outbox.append(tuple(page[n] for n in pages))

    def flush(self, port, between: Callable[[], None] | None = None) -> None:
        """Every page held, `between` called after each (the daemon's drain, so that a trigger
        that comes in meanwhile waits for one page's send, not for a computation's four), and
        the pages of what it answered sent too. A computation whose page does not pack (a value
        not finite) is an internal error, as its answer's or tick's would be; the others go out."""
        while self._outbox:
            outbox, self._outbox = self._outbox, []
            for pages in outbox:
                guarded(self.counts, self._send, port, pages, between)

    def _send(self, port, pages: tuple, between: Callable[[], None] | None) -> None:
        for page in pages:
            port.send(self.codec.pack(page))
            if between is not None:
                between()
