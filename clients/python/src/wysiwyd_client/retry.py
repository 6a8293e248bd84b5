"""When to call again: exponential backoff with jitter, or the server's RetryInfo."""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Callable, Optional

from .errors import WysiwydError

#: Called before each retry with (attempt just failed, its error, seconds about to be slept).
OnRetry = Callable[[int, WysiwydError, float], None]


@dataclass(frozen=True)
class RetryPolicy:
    """Retries of unary calls on RESOURCE_EXHAUSTED (the server's full batch queue) and UNAVAILABLE.

    Densify has no side effects, so any failed attempt may be repeated.
    Attempt ``n`` (1-based) that fails waits, before attempt ``n + 1``:

    * the server's ``google.rpc.RetryInfo.retry_delay`` when the status
      carries one (plus up to ``jitter`` of it, so clients told the same
      delay do not come back together); a hint above ``max_server_delay_s``
      ends the retries at once;
    * otherwise ``uniform(0, min(max_backoff_s, initial_backoff_s * multiplier ** (n - 1)))``
      ("full jitter", as gRPC's own retry policy).

    Retries also stop once a call's ``timeout`` (the whole budget, not per
    attempt) would pass during the wait. ``max_attempts=1`` disables them.
    """

    max_attempts: int = 5
    initial_backoff_s: float = 0.05
    max_backoff_s: float = 2.0
    multiplier: float = 2.0
    jitter: float = 0.2
    max_server_delay_s: float = 30.0

    def delay(self, attempt: int, err: WysiwydError, rng: Optional[random.Random] = None) -> Optional[float]:
        """Seconds to wait after failed attempt ``attempt``, or ``None`` to give up."""
        if attempt >= self.max_attempts or not err.retryable:
            return None
        r = rng or random
        if err.retry_delay is not None:
            if err.retry_delay > self.max_server_delay_s:
                return None
            return err.retry_delay * (1.0 + r.uniform(0.0, self.jitter))
        cap = min(self.max_backoff_s, self.initial_backoff_s * self.multiplier ** (attempt - 1))
        return r.uniform(0.0, cap)


NO_RETRY = RetryPolicy(max_attempts=1)
