"""Run a module under tracemalloc, writing a snapshot of its heap each time it gets SIGUSR1:

    python -X tracemalloc=1 bench/_traced.py SNAPSHOT_PREFIX -m MODULE ARGS...

so the soak can compare a process's heap late in the run with its heap early on, without a
hook in the service. The handler runs between bytecodes of the main thread; a dump takes
tens of milliseconds, so an update near a snapshot may be missed (the soak counts them).
"""
import runpy
import signal
import sys
import tracemalloc


def main() -> None:
    prefix, flag, module, *args = sys.argv[1:]
    assert flag == "-m", "usage: _traced.py SNAPSHOT_PREFIX -m MODULE ARGS..."
    if not tracemalloc.is_tracing():
        tracemalloc.start()
    taken = []

    def dump(*_):
        taken.append(1)
        tracemalloc.take_snapshot().dump(f"{prefix}.{len(taken)}.snap")

    signal.signal(signal.SIGUSR1, dump)
    sys.argv = [module, *args]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
