"""The asyncio tasks a connection runs beside its receive loop: cancelled and awaited on the way out."""
from __future__ import annotations

import asyncio
from typing import Iterable


async def cancel_all(tasks: Iterable[asyncio.Future]) -> None:
    """Cancel ``tasks`` and wait until every one has finished; what they raise (cancellation included) is dropped."""
    tasks = list(tasks)
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
