"""ament_python set-up: `colcon build` installs the console scripts into lib/singularity_monitor.

After installing (and after `develop`, what `colcon build --symlink-install` runs) it fills
numba's on-disk cache for the installed copy, so that the first run after a build does not
compile (see docs/install.md, "The first run after colcon build"). It is skipped for a staged
install (--root: a wheel or a binary package, which may run on another CPU, and numba's cache
is specific to the CPU it was compiled on) and with SINGULARITY_MONITOR_WARM_CACHE=0.
"""
import os
import re
import shutil
import subprocess
import sys
import tempfile
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.develop import develop
from setuptools.command.install import install

PACKAGE = "singularity_monitor"
SOURCE = Path(__file__).resolve().parent
# package.xml holds the one version number; setup.py and __version__ read it from there.
VERSION = re.search(r"<version>([^<]+)</version>", (SOURCE / "package.xml").read_text()).group(1)

# Run in a fresh interpreter with only the installed copy importable: the warm-up command
# (commands/warm_up.py: the kernel groups compiled at once in separate processes, then analyze
# and replay on the package's reference bag). numba writes each compiled kernel next to the
# installed source file.
WARM_UP = """
import sys
from singularity_monitor.commands.main import main
sys.exit(main(["warm-up"]))
"""
NUMBA_CACHE = ("*.nbi", "*.nbc")


def warm_numba_cache(import_root: Path, prefix: Path | None = None) -> list[str]:
    """Fill numba's cache for the copy of the package under import_root; returns the cache
    files it created. The source tree's cache files for this Python are copied first: numba
    keys an entry on the source file's content, the function's bytecode and the CPU, and loads
    only entries that match, so a copy from an identical source file is valid and spares a
    compile; the run after it compiles whatever is missing or stale."""
    if os.environ.get("SINGULARITY_MONITOR_WARM_CACHE", "1") == "0":
        return []
    installed = import_root / PACKAGE
    before = set(_cache_files(installed))
    if installed.resolve() != (SOURCE / PACKAGE).resolve():
        _seed_from_source(installed)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PYTHONPATH"] = str(import_root)
    if prefix is not None:  # where install_data put share/singularity_monitor
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(
            p for p in (str(prefix), os.environ.get("AMENT_PREFIX_PATH", "")) if p)
    with tempfile.TemporaryDirectory() as cwd:  # not the source tree: it must not be imported
        proc = subprocess.run([sys.executable, "-c", WARM_UP], cwd=cwd, env=env,
                              capture_output=True, text=True)
    print(proc.stdout.strip())  # the one progress line (colcon shows it with console_direct+)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        print(f"warning: numba cache not filled, the first run will compile ({tail})",
              file=sys.stderr)
    return sorted(set(_cache_files(installed)) - before)


def _cache_files(package_dir: Path) -> list[str]:
    return [str(p) for pattern in NUMBA_CACHE for p in package_dir.rglob(f"__pycache__/{pattern}")]


def _seed_from_source(installed: Path) -> None:
    tag = f".py{sys.version_info.major}{sys.version_info.minor}"
    for pattern in NUMBA_CACHE:
        for src in (SOURCE / PACKAGE).rglob(f"__pycache__/{pattern}"):
            if tag not in src.name:
                continue
            rel = src.relative_to(SOURCE / PACKAGE)
            dst = installed / rel
            if (dst.parent.parent / f"{src.name.split('.')[0]}.py").is_file():
                dst.parent.mkdir(exist_ok=True)
                shutil.copy2(src, dst)


class InstallAndWarm(install):
    """`setup.py install` (colcon build), then numba's cache filled in the install tree; the
    cache files are added to the install record, so colcon's uninstall step removes them."""

    def run(self):
        super().run()
        if self.root:  # staged for a wheel or a binary package: it may run on another CPU
            return
        created = warm_numba_cache(Path(self.install_lib), Path(self.install_data))
        if self.record and created:
            with open(self.record, "a", encoding="utf-8") as record:
                record.writelines(f"{path}\n" for path in created)


class DevelopAndWarm(develop):
    """`setup.py develop` (colcon build --symlink-install): the package is imported through a
    symlink to the source tree, whose __pycache__ then holds the cache."""

    def run(self):
        super().run()
        if not self.uninstall:
            warm_numba_cache(Path(sys.argv[0]).absolute().parent)


setup(
    name=PACKAGE,
    version=VERSION,
    packages=find_packages(exclude=["test", "bench"]),
    package_data={PACKAGE: ["offline/templates/*"]},  # the report pages (jinja2 templates)
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # params files, the PlotJuggler / Foxglove layouts and the aggregator's analyzers
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")
         + glob("config/*.json")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/docs", glob("docs/*.md")),  # what --help points to
        (f"share/{PACKAGE}/urdf", glob("urdf/*.urdf")),
        (f"share/{PACKAGE}/bags/reference", glob("bags/reference/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="singularity_monitor developers",
    maintainer_email="dev@singularity-monitor.invalid",
    description="Live and offline singularity margins (Theorems 1 and 2) for serial manipulators.",
    license="Apache-2.0",
    tests_require=["pytest"],
    cmdclass={"install": InstallAndWarm, "develop": DevelopAndWarm},
    entry_points={
        "console_scripts": [
            f"analyze = {PACKAGE}.commands.main:analyze_main",
            f"describe = {PACKAGE}.commands.main:describe_main",
            f"monitor = {PACKAGE}.commands.main:monitor_main",
            f"tracer = {PACKAGE}.commands.main:tracer_main",
            f"replay = {PACKAGE}.commands.main:replay_main",
            f"play = {PACKAGE}.commands.main:play_main",
            f"validate = {PACKAGE}.commands.main:validate_main",
            f"demo = {PACKAGE}.commands.main:demo_main",
            f"record = {PACKAGE}.commands.main:record_main",
            f"repair = {PACKAGE}.commands.main:repair_main",
            f"fleet = {PACKAGE}.commands.main:fleet_main",
            f"warm-up = {PACKAGE}.commands.main:warm_up_main",
        ],
    },
)
