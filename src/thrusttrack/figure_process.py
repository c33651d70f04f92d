"""A run's figures drawn in a Python process of their own, while this one simulates.

Drawing the two figures of :meth:`thrusttrack.SimResult.plot` (importing matplotlib,
laying out text and ticks) takes about as long as a warm simulation, and both hold
Python's interpreter lock, so a thread would not overlap them. The command line starts a
:class:`FigureProcess` before it simulates: that process imports matplotlib (at a lower
priority, nice 10) on another core meanwhile. :meth:`FigureProcess.draw` hands it the result and a folder
(it then draws while this process writes the data files), :meth:`FigureProcess.wait`
returns when both PNGs are written, or raises the error that stopped it (an OSError
as such, so a full disk is still an output error). The figures are exactly those of
``result.plot(folder, title=...)``: the same function draws them.

The process is told everything on its standard input (one pickled request per draw)
and answers on its standard output; it writes nothing but the PNGs into the folder it
is given, and ends when its input closes (this process ended) or when :meth:`close` kills
it. Ctrl-C is this process's alone: the figure process runs in a session of its own (the
terminal's Ctrl-C does not reach it) and ignores SIGINT. No JAX here, nor in the process.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import warnings

__all__ = ["FigureProcess", "FigureProcessError", "serve"]

# the process: the parent's module search path, then serve() (argv[1]: the path as JSON)
_CODE = ("import sys, json; sys.path[:] = json.loads(sys.argv[1]); "
         "from thrusttrack.figure_process import serve; serve()")
NICE = 10  # the figure process's lower priority: the run's process comes first on a busy machine
_WARNINGS_KEPT = (UserWarning, RuntimeWarning, DeprecationWarning, FutureWarning)


class FigureProcessError(RuntimeError):
    """The figure process ended without answering (it crashed or was killed)."""


class FigureProcess:
    """A process that draws :meth:`SimResult.plot`'s figures on request (one run's).

    Started at construction; ``draw`` then ``wait`` (once or more), ``close`` at the end
    (also as a context manager). Raises OSError if the process cannot be started.
    """

    def __init__(self):
        self._stderr = tempfile.TemporaryFile()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-c", _CODE, json.dumps(sys.path)], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=self._stderr, env=dict(os.environ, MPLBACKEND="Agg"),
                start_new_session=True)  # out of the terminal's process group: Ctrl-C is this process's
        except BaseException:
            self._stderr.close()
            raise
        self._pending = False

    def draw(self, result, out_dir: str, title: str | None = None) -> None:
        """Start drawing ``result``'s figures into ``out_dir`` (an existing folder); returns at once."""
        if self._pending:
            raise RuntimeError("FigureProcess.draw: wait() for the previous figures first")
        try:
            pickle.dump((result, os.fspath(out_dir), title), self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.flush()
        except BrokenPipeError:
            self._died()
        self._pending = True

    def wait(self) -> None:
        """Block until the figures asked for are written; re-raise what stopped them,
        re-issue the warnings they gave."""
        if not self._pending:
            raise RuntimeError("FigureProcess.wait: nothing was asked for (draw first)")
        self._pending = False
        try:
            kind, payload = pickle.load(self._proc.stdout)
        except EOFError:
            self._died()
        if kind == "error":
            raise payload
        for message, category in payload:
            warnings.warn(message, category, stacklevel=2)

    def close(self) -> None:
        """End the process at once (killed: it writes nothing but the figures asked for,
        and those are complete when :meth:`wait` has returned)."""
        proc = self._proc
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for f in (proc.stdin, proc.stdout, self._stderr):
            try:
                f.close()
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _died(self):
        rc = self._proc.wait()
        self._stderr.seek(0)
        lines = self._stderr.read().decode("utf-8", "replace").strip().splitlines()
        raise FigureProcessError(f"the process drawing the figures ended (exit code {rc})"
                                 + (f": {lines[-1]}" if lines else "")) from None


def _kept(category):
    return next((c for c in _WARNINGS_KEPT if issubclass(category, c)), UserWarning)


def serve(inp=None, out=None) -> None:
    """The figure process: answer draw requests from ``inp`` on ``out`` until ``inp`` ends."""
    # Ctrl-C is the parent's (it kills this process before it removes its temporary folder,
    # or it exits and this one reads the end of its input); started in a session of its own,
    # this process does not get the terminal's, and it ignores one sent to it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(os, "nice"):
        os.nice(NICE)  # its imports yield to the run (they have until the run ends)
    inp = sys.stdin.buffer if inp is None else inp
    out = sys.stdout.buffer if out is None else out
    # everything a draw needs, imported before the request comes (while the run simulates)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mpl_toolkits.mplot3d  # noqa: F401  (the 3-D axes: imported on first use otherwise)

    from . import plotting, result  # noqa: F401  (result: what the request unpickles to)

    while True:
        try:
            result, out_dir, title = pickle.load(inp)
        except EOFError:
            return
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                for fig in result.plot(out_dir, title=title).values():
                    plt.close(fig)
                reply = ("ok", [(str(w.message), _kept(w.category)) for w in caught])
            except Exception as exc:  # handed to the parent, which raises it
                reply = ("error", exc)
        try:
            data = pickle.dumps(reply)
        except Exception:
            exc = reply[1]
            data = pickle.dumps(("error", RuntimeError(f"drawing the figures: {type(exc).__name__}: {exc}")))
        out.write(data)
        out.flush()
