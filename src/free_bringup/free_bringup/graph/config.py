"""A graph config: find it, load it, check it, apply ``--set`` overrides.  No rclpy.

A graph config (``config/sim.yaml``, ``rig_*.yaml`` or a user's file) is a mapping of
*graph settings* (:data:`GRAPH_SETTINGS`: ``channel``, ``clock_mode``, ``record``, …, each
with its check) and *node sections* (:data:`NODE_SECTIONS`: ``controller: {kp: …}``, a
mapping of that node's parameters).  Anything else is refused with a one-line reason — a
typo (``clock_mod``, ``contoller.kp``), the experiments table passed as a graph config
(``--config experiments``) or a section that is not a mapping (``controller: [1, 2]``)
would otherwise run the defaults silently.

``--set node.param=value`` of a node whose parameters are declared in a plain-data table
(:data:`PARAM_TABLES`: the controller, the simulator, the pressure schedule) is checked
against that table here, before anything starts: an unknown name, a value of the wrong
type or outside its range is refused in one line (:class:`SettingError`, exit code 2).
For the other sections, whether a node has a parameter and accepts the value is the
node's own word: it refuses an unknown one at start (``free_common.params.check_overrides``).
"""
from __future__ import annotations

import difflib
import os

import yaml


class LaunchError(RuntimeError):
    pass


class SettingError(LaunchError):
    """A ``--set`` the graph cannot take (refused before anything starts: exit code 2)."""


# Default config per graph.  ``rig`` and ``module`` default to the real Bucknell hardware:
# the stand-ins (simulated DAQ, emulated IMU) are only ever used when asked for by name
# (``--config rig_simulated``), never as a silent default.
DEFAULT_CONFIGS = {'sim': 'sim.yaml', 'rig': 'rig_bucknell.yaml', 'module': 'rig_bucknell.yaml'}


def config_dir() -> str:
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('free_bringup'), 'config')


def resolve_config(path: str | None, graph: str) -> str:
    """Path of a graph config: ``path`` if it is a file, else the shipped config of that
    name (``rig_simulated`` or ``rig_simulated.yaml``), else the graph's default."""
    if path is None:
        return os.path.join(config_dir(), DEFAULT_CONFIGS.get(graph, f'{graph}.yaml'))
    if os.path.exists(path) or os.sep in path:
        return path
    name = path if path.endswith(('.yaml', '.yml')) else f'{path}.yaml'
    shipped = os.path.join(config_dir(), name)
    if os.path.exists(shipped):
        return shipped
    avail = sorted(f[:-5] for f in os.listdir(config_dir()) if f.endswith('.yaml'))
    raise LaunchError(f'config {path!r}: no such file, and no shipped config of that name '
                      f'(shipped: {", ".join(avail)})')


def load_config(path: str | None, graph: str) -> dict:
    """Graph config: ``path`` (a file or a shipped config name), else the graph's default
    (:data:`DEFAULT_CONFIGS`); checked with :func:`check_config`."""
    path = resolve_config(path, graph)
    try:
        with open(path) as fh:
            cfg = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise LaunchError(f'config {path}: not valid YAML ({str(exc).splitlines()[0]})') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LaunchError(f'config {path}: cannot read it ({exc})') from None
    if cfg is None:
        cfg = {}
    if not isinstance(cfg, dict):
        raise LaunchError(f'config {path}: expected a mapping of graph settings and node sections, '
                          f'got a {type(cfg).__name__}')
    check_config(cfg, str(path))
    return cfg


def check_config(cfg: dict, where: str = 'config') -> None:
    """Refuse (:class:`LaunchError`, one line) a key that is neither a graph setting nor a
    node section, a graph setting that fails its check, a node section that is not a mapping."""
    for key, value in cfg.items():
        if key in GRAPH_SETTINGS:
            why = GRAPH_SETTINGS[key](value)
            if why:
                raise LaunchError(f'{where}: {key} {why}')
        elif key in NODE_SECTIONS:
            if value is None:
                cfg[key] = {}
            elif not isinstance(value, dict):
                raise LaunchError(f'{where}: {key} must be a mapping of {key} parameters '
                                  f'(e.g. {key}: {{rate: 500.0}}), got {type(value).__name__} {value!r}')
        else:
            raise LaunchError(f'{where}: unknown key {key!r}{_hint(key, cfg)}')


def _hint(key, cfg: dict) -> str:
    close = difflib.get_close_matches(str(key), list(GRAPH_SETTINGS) + list(NODE_SECTIONS), n=1, cutoff=0.6)
    if close:
        return f' (did you mean {close[0]!r}?)'
    if isinstance(cfg.get(key), dict) and ('kind' in cfg[key] or 'schedule' in cfg[key]):
        return (' -- this looks like the experiments table (config/experiments.yaml), not a graph config: '
                'name the experiment instead (./free experiment --list)')
    return (f'; a graph config has graph settings ({", ".join(sorted(GRAPH_SETTINGS))}) and node sections '
            f'({", ".join(sorted(NODE_SECTIONS))})')


def apply_overrides(cfg: dict, sets: list[str]) -> dict:
    """``node.param=value`` (a node's parameter) or ``key=value`` (a graph setting such as
    ``clock_mode``) overrides; values are parsed as YAML (1e4, true, [0,0,1], text).  An
    unknown setting or section is refused; an unknown parameter by the node at its start."""
    for item in sets or []:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise LaunchError(f'--set expects node.param=value or key=value, got {item!r}')
        if '.' not in key:
            if key in NODE_SECTIONS:
                raise LaunchError(f'--set {item!r}: {key} is a node section; use {key}.param=value')
            if key not in GRAPH_SETTINGS:
                raise LaunchError(f'--set {item!r}: unknown graph setting {key!r}{_hint(key, {})}')
            v = _yaml_value(item, value)
            why = GRAPH_SETTINGS[key](v)
            if why:
                raise LaunchError(f'--set {item!r}: {key} {why}')
            cfg[key] = v
            continue
        node, param = key.split('.', 1)
        if node not in NODE_SECTIONS:
            raise LaunchError(f'--set {item!r}: unknown node section {node!r}{_hint(node, {})}')
        if not param:
            raise LaunchError(f'--set {item!r}: expected {node}.PARAM=VALUE')
        cfg.setdefault(node, {})
        if cfg[node] is None:
            cfg[node] = {}
        if not isinstance(cfg[node], dict):
            raise LaunchError(f'--set {item!r}: {node} is not a node section')
        v = _yaml_value(item, value)
        check_node_param(node, param, v, f'--set {item}')
        cfg[node][param] = v
    return cfg


# Node sections whose parameters are declared in a plain-data table (free_common.param_table):
# ``module:TABLE``; the node declares from the same table, so the two cannot disagree.
PARAM_TABLES = {
    'controller': 'free_control.node_params:CONTROLLER',
    'pressure_schedule': 'free_control.node_params:PRESSURE_SCHEDULE',
    'simulator': 'free_sim.node_params:SIMULATOR',
}


def param_table(section: str) -> dict | None:
    """``{name: Param}`` of ``section``'s node (with rclpy's own parameters), None without a table."""
    target = PARAM_TABLES.get(section)
    if target is None:
        return None
    import importlib

    from free_common.param_table import RCLPY_PARAMS, table_dict
    mod, attr = target.split(':')
    return table_dict(RCLPY_PARAMS, getattr(importlib.import_module(mod), attr))


def check_node_param(section: str, name: str, value, where: str) -> None:
    """Refuse (:class:`SettingError`, one line) ``section.name=value`` the node would refuse at
    start; nothing is checked for a section without a table (the node checks it)."""
    table = param_table(section)
    if table is None or name.startswith('qos_overrides.'):
        return
    p = table.get(name)
    if p is None:
        close = difflib.get_close_matches(name, list(table), n=1, cutoff=0.6)
        hint = f" (did you mean {section}.{close[0]}?)" if close else f'; its parameters: {", ".join(sorted(table))}'
        raise SettingError(f'{where}: {section} has no parameter {name!r}{hint}')
    why = p.problem(value)
    if why:
        raise SettingError(f'{where}: {section}.{name} {why}, got {value!r}')


def _yaml_value(item: str, value: str):
    try:
        return yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise LaunchError(f'--set {item!r}: not a YAML value ({str(exc).splitlines()[0]})') from None


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


# Top-level graph settings the graph builders read (graph.sim / graph.rig), with their checks;
# a typo (``clock_mod``) is refused instead of silently running the default.
GRAPH_SETTINGS = {
    'channel': lambda v: None if _is_int(v) and 0 <= v <= 99 else f'must be an integer 0-99, got {v!r}',
    'clock_mode': lambda v: None if v in ('lockstep', 'realtime') else f"must be 'lockstep' or 'realtime', got {v!r}",
    'record': lambda v: None if isinstance(v, bool) else f'must be true or false, got {v!r}',
    'use_sim_time': lambda v: None if isinstance(v, bool) else f'must be true or false, got {v!r}',
    'rig_run': lambda v: None if isinstance(v, bool) else f'must be true or false, got {v!r}',
    # the camera chain (graph.camera): camera(_sim) → camera_tracker → rotation_fusion → controller
    'camera': lambda v: None if isinstance(v, bool) else f'must be true or false, got {v!r}',
    'camera_calibration': lambda v: None if isinstance(v, str) and v else f'must be a YAML path, got {v!r}',
    'paused': lambda v: None if isinstance(v, bool) else f'must be true or false, got {v!r}',
    'composed': lambda v: None if isinstance(v, bool) else f'must be true or false, got {v!r}',
    # network reach (free_common.network): {peers: [HOST, ...]} | {range: subnet} | {domain: N}
    'network': lambda v: _network_problem(v),
}


# A graph that reaches beyond localhost (free_common.network) gets the controller's link
# safety unless its config sets it: operator commands with a deadline, and the link-loss
# policy (free_control.link; docs/deployment.md).  Localhost-only graphs keep them off.
LINK_DEFAULTS = {'command_max_age': 0.5, 'operator_timeout': 1.0}


def arm_link_guard(cfg: dict, reach) -> str:
    """Set :data:`LINK_DEFAULTS` in ``cfg['controller']`` (unless set) when ``reach`` is not
    localhost-only; returns what the controller will do, for the front end's line ('' if nothing)."""
    if reach.mode == 'localhost':
        return ''
    ctl = cfg.setdefault('controller', {})
    if ctl is None:
        ctl = cfg['controller'] = {}
    for k, v in LINK_DEFAULTS.items():
        ctl.setdefault(k, v)
    age, timeout = float(ctl['command_max_age']), float(ctl['operator_timeout'])
    policy = ctl.get('link_loss_policy', 'vent')
    return ('controller: ' + (f'operator commands older than {age:g} s refused' if age > 0 else 'no command deadline')
            + ', ' + (f'no operator heartbeat for {timeout:g} s → {policy}' if timeout > 0 else 'no link-loss policy'))


def _network_problem(v):
    from free_common.network import check_section
    return check_section(v)

# Node sections a graph builder reads (graph.sim, graph.rig, graph.camera): each one node's
# (or, ``imu``/``module``, one driver's) parameters.
NODE_SECTIONS = {
    'simulator', 'controller', 'pressure_schedule', 'recorder',                  # sim graphs
    'regulator', 'imu', 'module',                                                # rig graphs
    'camera_sim', 'camera_driver', 'camera_tracker', 'rotation_fusion', 'image_compressor',  # camera chain
    'console',                                                                   # ./free launch --console
}


