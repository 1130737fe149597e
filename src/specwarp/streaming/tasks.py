"""The asyncio pieces of a connection: the newest-only slot between two of its tasks, and the tasks it
runs beside its receive loop, cancelled and awaited on the way out."""
from __future__ import annotations

import asyncio
from typing import Generic, Iterable, TypeVar

T = TypeVar("T")


class Newest(Generic[T]):
    """A slot holding the newest item only: :meth:`put` replaces what waits there, :meth:`take` waits
    for an item and empties the slot (a queue of length one that drops the older item)."""

    def __init__(self) -> None:
        self.item: T | None = None
        self._event = asyncio.Event()

    def put(self, item: T) -> bool:
        """Store ``item``; True when it replaced one that was not taken yet."""
        replaced = self.item is not None
        self.item = item
        self._event.set()
        return replaced

    async def take(self) -> T:
        while True:
            await self._event.wait()
            self._event.clear()
            item, self.item = self.item, None
            if item is not None:
                return item


async def cancel_all(tasks: Iterable[asyncio.Future]) -> None:
    """Cancel ``tasks`` and wait until every one has finished; what they raise (cancellation included) is dropped."""
    tasks = list(tasks)
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
