"""Ctrl-C landing inside a run's bookkeeping: an executor handing out given futures, and a store whose first
write is interrupted (its transaction rolled back, as a KeyboardInterrupt inside it leaves it)."""

from concurrent.futures import Future

from robotctl.sim.learning.store import Store


def finished(result: dict) -> Future:
    future: Future = Future()
    future.set_result(result)
    return future


class GivenPool:
    """Each `submit` returns the next of `futures`, whatever it is asked to run."""

    def __init__(self, futures: list[Future]) -> None:
        self.futures = list(futures)

    def submit(self, fn, task) -> Future:
        return self.futures.pop(0)


class InterruptedStore(Store):
    calls = 0

    def add_evaluations(self, rows) -> None:
        self.calls += 1
        if self.calls == 1:
            raise KeyboardInterrupt  # as if it landed inside; the transaction rolled back
        super().add_evaluations(rows)
