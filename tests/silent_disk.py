"""A disk that stops answering, for the tests of safety R12 and R13: a store's writes block until
`answer` is set, then land in the order they began."""

from __future__ import annotations

import threading


class SilentDisk:
    """Makes `store`'s writes named `methods` (StateStore.save, .save_latch) wait for `answer`
    (at most 30 s); `written` lists what each write wrote (its first argument), once it did;
    `restore` puts the store's own writes back."""

    def __init__(self, store, *methods: str) -> None:
        self.answer = threading.Event()
        self.written: list = []
        self._store = store
        self._real = {name: getattr(store, name) for name in methods}
        for name, write in self._real.items():
            setattr(store, name, self._silent(write))

    def _silent(self, write):
        def wait_then_write(*args):
            self.answer.wait(30)
            write(*args)
            self.written.append(args[0])
        return wait_then_write

    def restore(self) -> None:
        self.answer.set()
        for name, write in self._real.items():
            setattr(self._store, name, write)
