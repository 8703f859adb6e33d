"""``data=pico_sim``: the embedded default data set, rendered on first use and then cached.

The set is rendered by :func:`pico_lab.sim.dataset.ensure_dataset` into
``<data_dir>/pico_sim_<name>_<confighash>/`` (``data_dir`` defaults to ``${paths.data_dir}``) and
then read with the M2AD reader, so PiCo-Sim and the real M2AD go through the same code. A set
with the same config hash is reused; a partly rendered one is finished (resume).
"""

from __future__ import annotations

from pathlib import Path

from pico_lab.data.m2ad import M2ADDataModule, check_known_lights
from pico_lab.registry import register
from pico_lab.sim.dataset import SimDatasetConfig, ensure_dataset


@register("datamodule", "pico_sim")
class PicoSimDataModule(M2ADDataModule):
    """Render-if-absent PiCo-Sim (``sim``: the generation config) read as M2AD layout."""

    creates_root = True  # rendered on first use

    def __init__(self, data_dir: str, sim: dict | None = None, render_processes: int = 2, **reader_kwargs) -> None:
        """``render_processes``: parallel render processes when the set must be made (bytes do not depend on it)."""
        self.sim_config = SimDatasetConfig.from_dict(sim)
        self.data_dir = Path(data_dir)
        self.render_processes = render_processes
        if not reader_kwargs.get("categories"):
            reader_kwargs["categories"] = list(self.sim_config.categories)
        super().__init__(root=str(self.data_dir / self.sim_config.directory_name()), **reader_kwargs)
        # the set's lights are its config's: an unknown one is one line before anything is rendered
        check_known_lights(self.split_lights, set(self.sim_config.illuminations), "the PiCo-Sim set (data.sim)")

    def prepare_data(self) -> None:
        """Render the set unless a complete one with this config hash exists (rank 0 only in DDP)."""
        ensure_dataset(self.sim_config, self.data_dir, self.render_processes)

    def setup(self, stage: str | None = None) -> None:
        if not (Path(self.root) / "manifest.json").exists():
            self.prepare_data()  # used outside a Trainer (e.g. in a notebook)
        super().setup(stage)
