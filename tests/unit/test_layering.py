"""The layers, enforced: parse every module's imports (``ast``, so lazy imports inside functions
count too) and check them against the house rules of README "Layout".

- pure cores (navd/*.py but the shell: bus, app, cli, navctl, nodes/; drivers' packets,
  telegrams, protocol, sansio, config; services/sim/world.py) import no asyncio, zenoh, serial,
  threads, sockets or clock, nothing of navd's shell, no driver I/O and nothing of services;
- drivers import nothing of navd's shell (nor zenoh): the daemon wires them to the bus;
- navd never imports services, with one documented exception: ``navd demo`` (navd/cli.py) runs
  the simulator's scenario runner.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

NAVD_SHELL = {"navd.bus", "navd.app", "navd.cli", "navd.navctl", "navd.foxglove_bridge", "navd.client"}
SHELL_PREFIXES = ("navd.nodes",)
# no clock either: time comes into a core as an argument
IO_MODULES = {"asyncio", "zenoh", "serial", "threading", "socket", "subprocess", "selectors", "termios", "tty",
              "time"}
DRIVER_IO = {"drivers.session", "drivers.serial_link", "drivers.p2os.driver", "drivers.lms200.driver"}
PURE_DRIVERS = {"drivers.sansio", "drivers.bounds", "drivers.p2os.packets", "drivers.p2os.protocol", "drivers.p2os.config",
                "drivers.lms200.telegrams", "drivers.lms200.protocol", "drivers.lms200.config"}
PURE_SERVICES = {"services.sim.world"}
# navd -> services: the one exception (the demo drives the simulator's scenario runner).
SERVICES_ALLOWED = {"navd.cli"}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> set[str]:
    """Every module `path` imports (absolute names; `from x import y` also yields x.y)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _is(mod: str, names: set[str] | tuple[str, ...]) -> bool:
    return any(mod == n or mod.startswith(n + ".") for n in names)


def modules(*globs: str) -> list[Path]:
    return sorted(p for g in globs for p in ROOT.glob(g) if p.is_file())


PURE_CORES = [p for p in modules("navd/*.py")
              if module_name(p) not in NAVD_SHELL and p.name != "__init__.py"]


def test_the_sets_are_real_files():
    assert len(PURE_CORES) >= 20
    for name in NAVD_SHELL | DRIVER_IO | PURE_DRIVERS | PURE_SERVICES:
        assert (ROOT / (name.replace(".", "/") + ".py")).is_file(), name


@pytest.mark.parametrize("path", PURE_CORES + [ROOT / (n.replace(".", "/") + ".py")
                                               for n in sorted(PURE_DRIVERS | PURE_SERVICES)],
                         ids=lambda p: module_name(p))
def test_pure_cores_import_no_io_and_no_shell(path):
    bad = sorted(mod for mod in imports(path)
                 if _is(mod, IO_MODULES) or mod in NAVD_SHELL or _is(mod, SHELL_PREFIXES)
                 or _is(mod, DRIVER_IO) or _is(mod, ("services",)))
    assert not bad, f"{module_name(path)} is a pure core but imports {bad}"


@pytest.mark.parametrize("path", modules("drivers/**/*.py"), ids=lambda p: module_name(p))
def test_drivers_import_nothing_of_the_shell(path):
    bad = sorted(mod for mod in imports(path)
                 if mod in NAVD_SHELL or _is(mod, SHELL_PREFIXES) or _is(mod, ("zenoh", "services")))
    assert not bad, f"{module_name(path)} (a driver) imports {bad}"


@pytest.mark.parametrize("path", modules("navd/**/*.py"), ids=lambda p: module_name(p))
def test_navd_imports_services_only_for_the_demo(path):
    name = module_name(path)
    bad = sorted(mod for mod in imports(path) if _is(mod, ("services",)))
    if name in SERVICES_ALLOWED:
        return
    assert not bad, f"{name} imports {bad}; only navd demo (navd/cli.py) may use the simulator"


def test_config_does_not_pull_in_driver_io():
    # the config tree names the drivers' config structs, from their pure modules
    found = imports(ROOT / "navd/config.py")
    assert "drivers.p2os.config" in found and "drivers.lms200.config" in found
    assert not any(_is(m, DRIVER_IO) for m in found)


def test_the_checker_sees_lazy_and_relative_imports(tmp_path):
    # a guard against a checker that passes by seeing nothing
    assert "services.sim.scenario" in imports(ROOT / "navd/cli.py")          # inside a function
    assert "drivers.sansio" in imports(ROOT / "drivers/p2os/packets.py")      # relative
    assert "drivers.lms200.config.LMS200Config" in imports(ROOT / "drivers/lms200/driver.py")
