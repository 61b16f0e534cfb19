"""What a training run prints, and how it hears Ctrl-C / SIGTERM.

`Progress`: on a terminal a tqdm bar (env steps, steps/s, latest eval success, ETA) updated
once per chunk; when stdout is not a terminal (a log file, CI) one plain line per chunk;
with `quiet` nothing but the final summary (printed by the caller).

`StopSignals`: the first SIGINT / SIGTERM only sets a flag, so the host loop can finish the
chunk in flight, write a checkpoint and exit (130 / 143); a second one stops at once.
"""

from __future__ import annotations

import math
import signal
import sys
import time

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + signal number (shell habit)


def format_eta(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = max(0, int(seconds))
    return f"{seconds // 3600:d}h{seconds % 3600 // 60:02d}m{seconds % 60:02d}s"


def format_row(row: dict, names: list[str]) -> str:
    """`name value` pairs of the row's entries among `names`, 3 significant digits."""
    return " | ".join(f"{n} {row[n]:.3g}" for n in names if isinstance(row.get(n), float)
                      and math.isfinite(row[n]))


class Progress:
    """Per-chunk progress output: tqdm bar on a TTY, plain lines otherwise, or nothing."""

    def __init__(self, total_chunks: int, steps_per_chunk: int, *, start_chunk: int = 0,
                 quiet: bool = False, stream=None):
        self.total, self.steps_per_chunk = total_chunks, steps_per_chunk
        self.quiet = quiet
        self.stream = stream or sys.stdout
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._bar = None
        self._first = start_chunk
        self._steady_start: float | None = None
        self._steady_chunks = 0
        self._last_eval: float | None = None
        self._last_falls: float | None = None  # eval episodes that fell before g*, if any
        self.rate = float("nan")
        if self.tty and not quiet:
            from tqdm import tqdm  # noqa: PLC0415

            self._bar = tqdm(total=total_chunks * steps_per_chunk,
                             initial=start_chunk * steps_per_chunk, unit="step",
                             unit_scale=True, dynamic_ncols=True, file=self.stream,
                             bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} env steps "
                                        "[{elapsed}<{remaining}]{postfix}")

    def say(self, text: str) -> None:
        """A line outside the bar (suppressed when quiet)."""
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def chunk_done(self, chunk: int, row: dict, chunk_seconds: float) -> None:
        """Report chunk `chunk` (1-based); sets row['steps_per_second'] from steady chunks
        (the first chunk of a process includes compilation, so it is left out of the rate)."""
        now = time.perf_counter()
        if chunk == self._first + 1:
            self._steady_start = now
            self.rate = self.steps_per_chunk / max(chunk_seconds, 1e-9)
            eta = float("nan")
        else:
            self._steady_chunks += 1
            per_chunk = (now - self._steady_start) / self._steady_chunks
            self.rate = self.steps_per_chunk / per_chunk
            eta = per_chunk * (self.total - chunk)
        row["steps_per_second"] = self.rate
        if "eval_success" in row and math.isfinite(row["eval_success"]):
            self._last_eval = row["eval_success"]
            # On the ants most failed eval episodes are falls (docs/RESULTS.md, session 28):
            # say so beside the success, where any eval episode fell before reaching g*.
            falls = row.get("eval_fell_before_success")
            self._last_falls = falls if falls is not None and falls > 0 else None
        if self.quiet:
            return
        eval_text = "-" if self._last_eval is None else f"{self._last_eval:.3f}"
        if self._last_eval is not None and self._last_falls is not None:
            eval_text += f" (falls before g* {self._last_falls:.2f})"
        if self._bar is not None:
            self._bar.set_postfix_str(f"{self.rate:,.0f} steps/s, eval {eval_text}",
                                      refresh=False)
            self._bar.update(self.steps_per_chunk)
            return
        losses = [n for n in row if "loss" in n]  # whatever the learner reports
        eta_text = "compiling+first chunk" if chunk == self._first + 1 else \
            f"ETA {format_eta(eta)}"
        parts = [f"[{chunk}/{self.total}] steps {row['env_steps']:,}",
                 f"{self.rate:,.0f} steps/s",
                 format_row(row, ["success"]) + (f" eval {eval_text}"
                                                 if "eval_success" in row else ""),
                 format_row(row, losses), eta_text]
        print(" | ".join(p for p in parts if p), file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class StopSignals:
    """Context manager: SIGINT / SIGTERM request a clean stop instead of killing the run.

    `requested` is the first signal received (None if none). A second signal while a stop is
    pending raises KeyboardInterrupt (SIGINT) or SystemExit(143) (SIGTERM) at once.
    """

    def __init__(self):
        self.requested: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame):
        if self.requested is not None:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(EXIT_CODES.get(signum, 1))
        self.requested = signum

    def __enter__(self) -> StopSignals:
        for sig in EXIT_CODES:
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.requested, 1)

    @property
    def name(self) -> str:
        return signal.Signals(self.requested).name if self.requested else ""
