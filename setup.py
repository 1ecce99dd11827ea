"""The wheel carries the Hydra configs: the top-level ``configs/`` is copied into the built package as
``rl_prior/configs/``, so an install from a wheel or an index trains without the repository
(``rl_prior.paths.config_dir`` finds either). Everything else is in ``pyproject.toml``."""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithConfigs(build_py):
    def run(self) -> None:
        super().run()
        source = Path(__file__).resolve().parent / "configs"
        for path in sorted(source.rglob("*.yaml")):
            target = Path(self.build_lib) / "rl_prior" / "configs" / path.relative_to(source)
            self.mkpath(str(target.parent))
            self.copy_file(str(path), str(target))


setup(cmdclass={"build_py": BuildPyWithConfigs})
