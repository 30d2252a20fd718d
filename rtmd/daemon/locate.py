"""Where an installed daemon keeps its operator socket and records, for ``rtmd ctl`` and ``rtmd records``.

The units (``systemd/rtmd.service``, ``systemd/rtmd@.service``) run ``rtmd run --config
/etc/rtmd/NAME.toml`` and force the state directory and the socket with ``Environment=`` lines,
whatever the file says; :data:`UNIT_ENVIRONMENT` holds those lines (a test checks them against the
unit files). The operator's command finds the daemon the same way, in this order:

1. an explicit ``--socket`` (ctl) or ``--db`` (records) without ``--config``/``--mold``: that path,
   nothing read;
2. ``--config FILE``: that file as ``rtmd run --config FILE`` reads it (a file in the installed
   config folder with the unit's overrides, see 4);
3. ``--mold NAME``: the template unit's instance ``rtmd@NAME``: ``/etc/rtmd/NAME.toml``, socket
   ``/run/rtmd/NAME/rtmd.sock``, records in ``/var/lib/rtmd/NAME``;
4. ``RTMD_CONFIG``: a config file (as ``--config``);
5. the installed single-mold config ``/etc/rtmd/rtmd.toml`` (``rtmd.service``).

Paths in a config file (records, socket) are relative to its ``service.state_directory``, which is
relative to the daemon's working directory; outside the installed layout that is the folder the
daemon was started in, so a relative one is reported as such.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DaemonPaths", "find_daemon", "unit_environment", "INSTALLED_CONFIG_DIR", "SINGLE_MOLD_NAME",
           "CONFIG_ENV", "NoDaemonConfig"]

#: The folder of the installed configuration files (systemd ``ConfigurationDirectory=rtmd``).
INSTALLED_CONFIG_DIR = Path("/etc/rtmd")
#: State folder of the units (``StateDirectory=rtmd``, ``rtmd/%i`` for the template).
INSTALLED_STATE_DIR = Path("/var/lib/rtmd")
#: Runtime folder of the units (``RuntimeDirectory=rtmd``, ``rtmd/%i``).
INSTALLED_RUNTIME_DIR = Path("/run/rtmd")
#: The socket file name inside the runtime folder.
SOCKET_NAME = "rtmd.sock"
#: The config name of the single-mold unit ``rtmd.service`` (``/etc/rtmd/rtmd.toml``).
SINGLE_MOLD_NAME = "rtmd"
#: Environment variable naming a config file.
CONFIG_ENV = "RTMD_CONFIG"


class NoDaemonConfig(FileNotFoundError):
    """No way to find the daemon was given and no installed config exists (the message says what to pass)."""


@dataclass(frozen=True)
class DaemonPaths:
    """The daemon an operator command talks to.

    Attributes
    ----------
    socket : the operator socket file.
    records : the records database.
    source : how they were found (``--socket``, ``--config FILE``, ``--mold NAME``, ``RTMD_CONFIG=FILE``,
        ``the installed config FILE``), for messages.
    config : the config file read, or None.
    mold_path : the mold definition file the config names (None: the shipped reference mold).
    """

    socket: Path | None
    records: Path | None
    source: str
    config: Path | None = None
    mold_path: Path | None = None


def unit_environment(name: str) -> dict[str, str]:
    """The ``Environment=`` overrides the unit of config ``NAME`` applies (``rtmd`` -> ``rtmd.service``,
    any other -> ``rtmd@NAME.service``)."""
    sub = Path() if name == SINGLE_MOLD_NAME else Path(name)
    return {"RTMD_SERVICE__STATE_DIRECTORY": str(INSTALLED_STATE_DIR / sub),
            "RTMD_OPERATOR__SOCKET_PATH": str(INSTALLED_RUNTIME_DIR / sub / SOCKET_NAME)}


def _check_mold_name(name: str) -> str:
    if not name or "/" in name or name.startswith(".") or name.endswith(".toml"):
        raise ValueError(f"--mold {name!r}: give the instance name of rtmd@NAME (e.g. mold1), not a path")
    return name


def _from_config(path: Path, source: str, env: Mapping[str, str], config_dir: Path) -> DaemonPaths:
    """Paths as the daemon started on ``path`` sees them (a file of the installed folder: with its unit's overrides)."""
    from rtmd.daemon.config import load_config

    merged = dict(env)
    resolved = path.absolute()
    if resolved.parent == config_dir.absolute() and resolved.suffix == ".toml":
        merged.update(unit_environment(resolved.stem))
    cfg = load_config(path, env=merged)
    return DaemonPaths(socket=cfg.operator.socket_path, records=cfg.records.path, source=source, config=path,
                       mold_path=cfg.mold.path)


def find_daemon(*, socket: Path | None = None, db: Path | None = None, config: Path | None = None,
                mold: str | None = None, env: Mapping[str, str] | None = None,
                config_dir: Path | None = None) -> DaemonPaths:
    """The daemon's socket and records, found as the module docstring says.

    Parameters
    ----------
    socket, db : explicit paths (win over everything; with ``config`` or ``mold`` the other one comes
        from that config, else nothing is read).
    config : a config file (``--config``).
    mold : the template unit's instance name (``--mold``).
    env : environment (default ``os.environ``): ``RTMD_CONFIG`` and the ``RTMD_*`` overrides.
    config_dir : the installed config folder (default :data:`INSTALLED_CONFIG_DIR`; tests pass another).

    Raises
    ------
    NoDaemonConfig
        Nothing given and no installed config: the message lists what to pass.
    rtmd.daemon.config.ConfigError
        The config file cannot be read or is invalid.
    ValueError
        ``--config`` together with ``--mold``, or a mold name that is a path.
    """
    env = os.environ if env is None else env
    config_dir = INSTALLED_CONFIG_DIR if config_dir is None else config_dir
    if config is not None and mold is not None:
        raise ValueError("give --config or --mold, not both")
    if (socket is not None or db is not None) and config is None and mold is None:
        # an explicit path: nothing else is read (an unreadable installed config does not matter)
        return DaemonPaths(socket=socket, records=db, source="--socket" if socket is not None else "--db")
    found: DaemonPaths | None = None
    if config is not None:
        found = _from_config(config, f"--config {config}", env, config_dir)
    elif mold is not None:
        path = config_dir / f"{_check_mold_name(mold)}.toml"
        if not path.is_file() and (socket is None or db is None):
            raise NoDaemonConfig(f"--mold {mold}: no config {path} (rtmd@{mold} reads it; deploy/install.sh "
                                 f"--instance {mold} writes it)")
        if path.is_file():
            found = _from_config(path, f"--mold {mold} ({path})", env, config_dir)
    elif env.get(CONFIG_ENV):
        path = Path(env[CONFIG_ENV])
        found = _from_config(path, f"{CONFIG_ENV}={path}", env, config_dir)
    elif (config_dir / f"{SINGLE_MOLD_NAME}.toml").is_file() and (socket is None or db is None):
        path = config_dir / f"{SINGLE_MOLD_NAME}.toml"
        found = _from_config(path, f"the installed config {path}", env, config_dir)
    if found is None:
        if socket is None and db is None:
            raise NoDaemonConfig(
                f"no daemon to talk to: pass --config FILE, --mold NAME (rtmd@NAME), or the path itself "
                f"(--socket for ctl, --db for records), or set {CONFIG_ENV}; there is no installed config "
                f"{config_dir / (SINGLE_MOLD_NAME + '.toml')}")
        return DaemonPaths(socket=socket, records=db, source="--socket" if socket is not None else "--db")
    return DaemonPaths(socket=socket if socket is not None else found.socket,
                       records=db if db is not None else found.records,
                       source="--socket" if socket is not None else "--db" if db is not None else found.source,
                       config=found.config, mold_path=found.mold_path)
