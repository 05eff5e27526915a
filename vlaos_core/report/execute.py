"""Executing one notebook for `reproduce`: its parameters injected, its cells run by nbclient with what they
print echoed as it arrives, the executed copy written (text outputs portable: no machine's folders, a progress
bar's last state), a failure located (the cell with the error, or the one running when the kernel died), and
SIGINT / SIGTERM turned into `Interrupted` with the cell it arrived in.
"""
import asyncio
import os
import signal
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError

from vlaos_core.atomic import atomic_write_text

REPO = Path(__file__).resolve().parents[2]


def inject_parameters(nb, parameters: dict):
    """Insert a cell assigning `parameters` after the cell tagged `parameters` (at the top if none is)."""
    source = "# Parameters injected by `python -m vlaos_core reproduce`\n" + "".join(
        f"{name} = {value!r}\n" for name, value in parameters.items())
    cell = nbformat.v4.new_code_cell(source, metadata={"tags": ["injected-parameters"]})
    tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.get("metadata", {}).get("tags", [])]
    if not tagged:
        print("warning: no cell tagged 'parameters'; injecting the parameters at the top", file=sys.stderr)
    nb.cells.insert(tagged[0] + 1 if tagged else 0, cell)
    return nb


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived while a notebook ran (a BaseException, like KeyboardInterrupt, so no
    `except Exception` in between swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.notebook, self.cell, self.cell_source = None, None, ""   # where it arrived, if in a notebook's cell
        self.exit_code = 128 + signum   # the shell's convention: 130 for SIGINT, 143 for SIGTERM


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def catch_interrupts() -> None:
    """SIGINT and SIGTERM raise Interrupted (between notebooks; nbclient resets them after each one)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _raise_interrupted)


class EchoingClient(NotebookClient):
    """A NotebookClient that also writes the cells' printed text to `echo` (a file) as the kernel sends it,
    remembers which cell runs (a dead kernel leaves no error output to find the cell by), and on SIGINT or
    SIGTERM kills the kernel at once and records the signal (nbclient's own handler asks the busy kernel to
    shut down, which prints the kernel's socket errors, and forgets which signal it was)."""

    def __init__(self, nb, echo=None, **kwargs):
        super().__init__(nb, **kwargs)
        self.echo = echo
        self.running_cell = None
        self.interrupted_by = None
        self.on_notebook_start = self._take_signals
        self.on_cell_start = self._remember_cell

    def _take_signals(self, notebook):
        loop = asyncio.get_event_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, self._stop, signum)   # replaces nbclient's; it removes them at the end

    def _stop(self, signum):
        self.interrupted_by = signum
        self.shutdown_kernel = "immediate"
        asyncio.ensure_future(self._async_cleanup_kernel())

    async def _async_cleanup_kernel(self):
        if self.km is not None:   # after a signal nbclient cleans up a second time, on its way out
            await super()._async_cleanup_kernel()

    def _remember_cell(self, cell, cell_index):
        self.running_cell = cell_index

    def output(self, outs, msg, display_id, cell_index):
        if self.echo is not None and msg["msg_type"] == "stream":
            self.echo.write(msg["content"]["text"])
            self.echo.flush()
        return super().output(outs, msg, display_id, cell_index)


def execute_notebook(path: Path, out: Path, parameters: dict, cell_timeout: int | None = None, echo=None) -> dict:
    """Execute a copy of the notebook at `path` with `parameters` injected, write it to `out` (also when
    it fails) and return {"status", "wall_seconds"} plus, on failure, {"cell", "error"}. What the cells print
    is also written to `echo` (a file, e.g. sys.stderr) as it arrives."""
    nb = inject_parameters(nbformat.read(path, as_version=4), parameters)
    client = EchoingClient(nb, echo, timeout=cell_timeout, kernel_name="python3",
                           resources={"metadata": {"path": str(REPO)}})
    # The kernel imports the kit from this checkout whatever the caller's environment.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    start = time.perf_counter()
    outcome = {"status": "ok"}
    try:
        client.execute(env=env)
    except (CellExecutionError, CellTimeoutError, DeadKernelError) as error:
        outcome = {"status": "failed", **_failure(nb, error, client.running_cell)}
    except Exception:
        if client.interrupted_by is None:
            raise
    finally:
        catch_interrupts()
        atomic_write_text(out, nbformat.writes(portable_outputs(nb)))   # what ran, also when interrupted
    if client.interrupted_by is not None:
        interrupt = Interrupted(client.interrupted_by)
        interrupt.notebook, interrupt.cell = path, client.running_cell
        interrupt.cell_source = _first_line(nb.cells[client.running_cell]) if client.running_cell is not None else ""
        raise interrupt
    outcome["wall_seconds"] = round(time.perf_counter() - start, 1)
    return outcome


def portable_text(text: str) -> str:
    """A cell's printed text as a reader should see it: no path of this machine (the repository's own prefix
    cut, so `runs/quick/...` reads as it would anywhere), and of each line redrawn with carriage returns
    (a progress bar) only its last state."""
    text = text.replace(f"{REPO}{os.sep}", "").replace(str(REPO), ".")
    return "\n".join(line.rstrip("\r").rsplit("\r", 1)[-1] for line in text.split("\n"))


def portable_outputs(nb):
    """The executed notebook with portable_text applied to every text output (streams, plain-text results and
    tracebacks)."""
    for cell in nb.cells:
        for output in cell.get("outputs", []):
            if "text" in output:
                output["text"] = portable_text(output["text"])
            if "text/plain" in output.get("data", {}):
                output["data"]["text/plain"] = portable_text(output["data"]["text/plain"])
            if "traceback" in output:
                output["traceback"] = [portable_text(line) for line in output["traceback"]]
    return nb


def _first_line(cell) -> str:
    return cell.source.strip().splitlines()[0][:120] if cell.source.strip() else ""


def _failure(nb, error, running_cell: int | None = None) -> dict:
    """The failing cell (index in the executed copy, with the injected cell; first source line) and error:
    the cell with an error output, or (a dead kernel, a timeout) the cell that was running."""
    for index, cell in enumerate(nb.cells):
        for output in cell.get("outputs", []):
            if output.get("output_type") == "error":
                return {"cell": index, "cell_source": _first_line(cell),
                        "error": f"{output.get('ename')}: {output.get('evalue')}"}
    source = _first_line(nb.cells[running_cell]) if running_cell is not None else ""
    return {"cell": running_cell, "cell_source": source,
            "error": f"{type(error).__name__}: {str(error).strip()[-500:]}"}
