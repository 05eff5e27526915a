"""What every notebook does around its calls: resolve its parameters, then save and show what it makes.

    nb = Notebook.setup(profile="quick", seeds=None, runs_dir="runs", figures_dir=None)
    records, table = run_specs(nb.profile.sanity_grid(), nb.profile, root=nb.runs_dir, use_cache=True)
    nb.save(plots.table1_figure(table), "table1_success")     # figures/quick/table1_success.png, shown inline
    nb.write_csv(plots.table1_frame(table), "table1")
    nb.write_findings(verdicts, section="00_tour", title="Notebook 00: sanity check")

Relative paths are taken from the repository root, wherever the kernel was started (a notebook opened in
`notebooks/` runs in that folder). `seeds`, when given, replaces the profile's seeds. Every file is
written atomically.
"""
import dataclasses
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from vlaos_core.experiment.profiles import Profile, get_profile
from vlaos_core.experiment.results import atomic_write_text
from vlaos_core.experiment.run_folder import RunFolderMissing
from vlaos_core.report.findings import Verdict, write_findings_md
from vlaos_core.report.viz import save_figure

REPO_ROOT = Path(__file__).resolve().parents[2]


def _show(path: Path):
    try:
        from IPython.display import Image, display
    except ImportError:   # outside Jupyter: say where the file went
        print(path)
        return
    display(Image(filename=str(path)))


@dataclass(frozen=True)
class Notebook:
    profile: Profile
    runs_dir: Path
    figures_dir: Path

    @classmethod
    def setup(cls, profile: str = "smoke", seeds=None, runs_dir="runs", figures_dir=None) -> "Notebook":
        """The notebook's parameters resolved: the Profile (with `seeds` if given), the runs folder and the
        figures folder (None: figures/<profile>)."""
        resolved = get_profile(profile)
        if seeds is not None:
            if isinstance(seeds, (int, str)) or not all(isinstance(s, int) and s >= 0 for s in seeds):
                raise ValueError(f"seeds must be a list of integers >= 0 or None, got {seeds!r}")
            resolved = dataclasses.replace(resolved, seeds=tuple(seeds))
        figures = Path(figures_dir) if figures_dir is not None else Path("figures") / resolved.name
        nb = cls(resolved, REPO_ROOT / runs_dir, REPO_ROOT / figures)
        print(f"profile {resolved.name} ({resolved.description}): seeds {list(resolved.seeds)}, "
              f"{resolved.episodes_per_task} episodes per task, {resolved.train_steps} training steps\n"
              f"runs in {nb.runs_dir}, figures in {nb.figures_dir}")
        return nb

    def path(self, name: str) -> Path:
        """Where a file of this notebook goes: <figures_dir>/<name>."""
        return self.figures_dir / name

    def show(self, png) -> None:
        """Display a PNG written by another function (e.g. viz.contact_sheet) inline."""
        _show(Path(png))

    def save(self, fig, name: str) -> None:
        """Save a matplotlib figure as <figures_dir>/<name>.png and display it."""
        self.show(save_figure(fig, self.path(f"{name}.png")))

    @contextmanager
    def looking_inside(self):
        """Around a cell that looks inside trained runs (look_inside.trained_runs): where a run folder is absent
        (a redraw from committed records) the cell stops there and one line says what is missing, instead of
        a traceback; the tables and verdicts, made from the records alone, are unaffected."""
        try:
            yield
        except RunFolderMissing as error:
            print(f"(not shown: {error})")

    def write_csv(self, frame, name: str) -> Path:
        """Write a pandas table as <figures_dir>/<name>.csv."""
        return atomic_write_text(self.path(f"{name}.csv"), frame.to_csv(index=False))

    def write_findings(self, verdicts: list[Verdict], section: str, title: str, notes: str = "") -> None:
        """Print each verdict with its statistics and write them as this notebook's section of
        <figures_dir>/findings.md (the other notebooks' sections are kept)."""
        for verdict in verdicts:
            print(verdict.explain(), end="\n\n")
        print(write_findings_md(verdicts, self.path("findings.md"), title=title, section=section, notes=notes))
