"""``./free validate BAG``: open-loop validation of the lumped model against a bag.

The check the thesis did by hand in Sec. 6.2: drive the model of Eqs. (2.17)/(2.18)
(``free_sim.model.FreeModel``, fixed-step RK4) with the bag's *measured* pressure, held
between samples (zero-order hold, as the DAQ applies it), and compare the predicted with
the measured rotation (and elongation when the bag has it) by the normalised RMSD of
Eq. (6.3).

* Start: at rest in the static equilibrium of the first measured pressure.
* Both signals are compared relative to their value at the first pressure sample (the
  controller zeroes its rotation at start; a rig elongation tracker measures from its
  start position) -- ``relative=False`` compares absolute values.
* Model parameters: ``params`` (a parameter-set name, ``FILE.yaml`` with one flat
  parameter mapping such as ``./free identify`` writes, or ``FILE.yaml:SET`` for a
  parameter_sets file), else the bag's run metadata (``params`` mapping or
  ``params_set`` name).
No rclpy.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from free_analysis.bag.data import BagError
from free_analysis.bag.paths import find_bag
from free_analysis.bag.reader import read_bag
from free_analysis.metrics import DEG, experiment_time_zero, interp, rmsd_normalised
from free_analysis.outputs import clean_json, new_figure, save_figure, write_json
from free_analysis.report import output_dir
from free_analysis.signals import extension_signal, pressure_signal, rotation_signal
from free_common.units import PSI


class ParamsError(ValueError):
    pass


def resolve_params(spec=None, meta: dict | None = None):
    """FreeParams from a spec (name / YAML file / FILE:SET / mapping) or the run metadata."""
    from free_sim.model import FreeParams, load_parameter_set
    if isinstance(spec, FreeParams):
        return spec, 'given'
    if isinstance(spec, dict):
        return FreeParams.from_dict(spec), 'given mapping'
    meta = meta or {}
    try:
        if spec is None:
            for key in ('free_params', 'params'):
                if isinstance(meta.get(key), dict):
                    return FreeParams.from_dict(meta[key]), f'bag metadata {key}'
            name = meta.get('params_set')
            if not name:
                raise ParamsError('the bag has no params_set in its metadata; give --params NAME_OR_YAML')
            return load_parameter_set(str(name)), f'parameter set {name!r} (bag metadata)'
        spec = str(spec)
        path, _, set_name = spec.partition(':') if not Path(spec).exists() else (spec, '', '')
        if Path(path).is_file():
            import yaml
            doc = yaml.safe_load(Path(path).read_text()) or {}
            if isinstance(doc, dict) and 'parameter_sets' in doc:
                sets = doc['parameter_sets'] or {}
                if not set_name:
                    if len(sets) != 1:
                        raise ParamsError(f'{path} has several parameter sets; use {path}:NAME '
                                          f'(one of {", ".join(sets)})')
                    set_name = next(iter(sets))
                und = doc.get('undetermined') if isinstance(doc.get('undetermined'), dict) else {}
                missing = [k for k, v in (sets.get(set_name) or {}).items() if v is None and k in und]
                if missing:   # `./free identify` could not determine them: say so, do not guess
                    raise ParamsError(f'{path}:{set_name}: ' + '; '.join(
                        f'{k} is undetermined ({und[k].get("reason")}; needs: {und[k].get("needs")})'
                        for k in missing))
                return load_parameter_set(set_name, path), f'{path}:{set_name}'
            if isinstance(doc, dict) and isinstance(doc.get('parameters'), dict):
                doc = doc['parameters']
            return FreeParams.from_dict(doc), str(path)
        return load_parameter_set(spec), f'parameter set {spec!r}'
    except KeyError as exc:
        raise ParamsError(str(exc).strip('"')) from None
    except (OSError, ValueError) as exc:
        if isinstance(exc, ParamsError):
            raise
        raise ParamsError(f'bad model parameters ({exc})') from None


MAX_SUBSTEPS = 50_000_000    # integrator work bound (~1.4 h of data at the default 1e-4 s substep)


def _check_span(t_p: np.ndarray, max_substep: float) -> None:
    """Refuse, in one line, pressure times that would keep the integrator busy for hours: a
    corrupt stamp (a bit flip in a bag) makes one gap of years."""
    dts = np.diff(t_p)
    med = float(np.median(dts))
    k = int(np.argmax(dts))
    if dts[k] > max(60.0, 1000.0 * med):
        raise ValueError(f'pressure stamps jump by {dts[k]:.3g} s after sample {k} (t = {t_p[k]:.3f} s; '
                         f'median period {med:.3g} s): a corrupt stamp? use --t-end to validate up to it')
    steps = (t_p[-1] - t_p[0]) / max_substep
    if steps > MAX_SUBSTEPS:
        raise ValueError(f'{t_p[-1] - t_p[0]:.3g} s of pressure data at a {max_substep:g} s substep is more than '
                         f'{MAX_SUBSTEPS:.0e} integrator steps; use --t-end or a larger --max-substep')


def simulate_open_loop(params, t_p, p, t_end: float | None = None, max_substep: float = 1e-4,
                       initial_state=None):
    """Model response to the pressure samples (t_p, p), zero-order hold; state at each t_p.

    Returns (t, state) with state rows [s, φ, ṡ, φ̇] (n × 4), starting from ``initial_state``
    ([s, φ, ṡ, φ̇] at the first pressure sample) or, by default, at rest in the static
    equilibrium of p[0]."""
    from free_sim.model import FreeModel, static_equilibrium
    t_p = np.asarray(t_p, float)
    p = np.asarray(p, float)
    order = np.argsort(t_p, kind='stable')
    t_p, p = t_p[order], p[order]
    keep = np.concatenate([[True], np.diff(t_p) > 0])
    t_p, p = t_p[keep], p[keep]
    if t_end is not None:
        m = t_p <= t_end
        t_p, p = t_p[m], p[m]
    if t_p.size < 2:
        raise ValueError('need at least two pressure samples')
    _check_span(t_p, max_substep)
    if initial_state is None:
        s0, phi0 = static_equilibrium(params, float(p[0]))
        initial_state = [s0, phi0, 0.0, 0.0]
    model = FreeModel(params, state=[float(x) for x in initial_state], max_substep=max_substep)
    out = np.empty((t_p.size, 4))
    out[0] = model.state
    dts = np.diff(t_p)
    pl = p.tolist()
    for k, dt in enumerate(dts.tolist()):
        out[k + 1] = model.step(pl[k], dt)
    return t_p, out


INITIAL_STATES = ('auto', 'bag', 'rest')
# auto: the bag does not start at rest when its first measured position is this far from the
# model's static equilibrium at the first pressure (and more than AT_REST_FRACTION of the
# measured range), or it is moving faster than this
AT_REST_ROTATION = math.radians(0.5)      # rad
AT_REST_EXTENSION = 0.05e-3               # m
AT_REST_FRACTION = 0.05
AT_REST_RATE_TIME = 0.5                   # s: a rate moving this far in this long is not at rest
FIT_SAMPLES = 7                           # first samples the initial value and rate are fitted over


def initial_from_samples(t, x, t0: float, n: int = FIT_SAMPLES):
    """(value, rate) at ``t0`` from a quadratic least-squares fit over the first ``n``
    samples at or after it (a line with fewer than 4, the sample itself with one)."""
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    ok = np.isfinite(t) & np.isfinite(x) & (t >= t0 - 1e-12)
    t, x = t[ok][:n], x[ok][:n]
    if t.size == 0:
        return None
    if t.size == 1 or t[-1] - t[0] <= 0:
        return float(x[0]), 0.0
    deg = 2 if t.size >= 4 else 1
    c = np.polyfit(t - t0, x, deg)
    return float(np.polyval(c, 0.0)), float(np.polyval(np.polyder(c), 0.0))


def bag_initial_state(fp, t_first: float, p0: float, rot, ext):
    """The model's state [s, φ, ṡ, φ̇] at ``t_first`` from the bag's first samples (the
    measured rotation and extension are taken as the model's coordinates: the bench zeroes
    them at rest at 0 Pa, where the model's are ~0); a quantity the bag lacks starts at the
    static equilibrium of ``p0``.  Also: whether the bag starts away from rest, and why."""
    from free_sim.model import static_equilibrium
    s_eq, phi_eq = static_equilibrium(fp, float(p0))
    state = [s_eq, phi_eq, 0.0, 0.0]
    why = []
    for k, (meas, tol, unit, scale) in enumerate(((ext, AT_REST_EXTENSION, 'mm', 1e3),
                                                   (rot, AT_REST_ROTATION, '°', 1 / math.radians(1.0)))):
        if meas is None:
            continue
        got = initial_from_samples(meas[0], meas[1], t_first)
        if got is None:
            continue
        x0, v0 = got
        state[k], state[k + 2] = x0, v0
        xs = np.asarray(meas[1], float)
        span = float(np.nanmax(xs) - np.nanmin(xs)) if xs.size else 0.0
        lim = max(tol, AT_REST_FRACTION * span)
        eq = (s_eq, phi_eq)[k]
        name = ('extension', 'rotation')[k]
        if abs(x0 - eq) > lim:
            why.append(f'{name} starts {(x0 - eq) * scale:.3g} {unit} from the static equilibrium at '
                       f'{p0:.0f} Pa')
        elif abs(v0) * AT_REST_RATE_TIME > lim:
            why.append(f'{name} starts moving at {v0 * scale:.3g} {unit}/s')
    return state, why


def validate_bag(path, params=None, out_dir=None, plot: bool = True, relative: bool = True,
                 max_substep: float = 1e-4, t_end: float | None = None, initial_state: str = 'auto') -> dict:
    """Open-loop validation of the model against a bag (thesis Eq. 6.3 per quantity).

    ``initial_state``: where the model starts - ``rest`` (the static equilibrium of the first
    pressure), ``bag`` (rotation, extension and their rates from the bag's first samples,
    :func:`bag_initial_state`) or ``auto`` (default: ``bag`` when the bag does not start at
    rest - a free-vibration or mid-run bag - else ``rest``, so noise on a bag that starts at
    rest does not set the model moving)."""
    if initial_state not in INITIAL_STATES:
        raise ValueError(f'initial_state must be one of {", ".join(INITIAL_STATES)}, got {initial_state!r}')
    bag_path = find_bag(path)
    bag = read_bag(bag_path)
    fp, src = resolve_params(params, bag.meta)
    res = {'bag': str(bag_path), 'params_source': src, 'params': fp.to_dict(), 'relative': relative,
           'definition': 'thesis Eq. (6.3) with X_max = max |measured|', 'warnings': list(bag.warnings)}
    pres = pressure_signal(bag, 'pressure')
    if pres is None:
        pres = pressure_signal(bag, 'pressure_cmd')
        if pres is None:
            raise BagError(f'{bag_path}: no pressure or pressure_cmd topic to drive the model with')
        res['warnings'].append('no measured pressure topic: driving the model with pressure_cmd')
    res['pressure_source'] = pres[2]
    z = experiment_time_zero(bag)
    rot = rotation_signal(bag)
    ext = extension_signal(bag)
    t_p0 = float(np.min(pres[0]))
    p_first = float(np.asarray(pres[1], float)[int(np.argmin(pres[0]))])
    x0, why = bag_initial_state(fp, t_p0, p_first, rot, ext)
    use_bag = initial_state == 'bag' or (initial_state == 'auto' and bool(why))
    res['initial_state'] = {'mode': initial_state, 'used': 'bag' if use_bag else 'rest',
                            'state': [float(v) for v in x0] if use_bag else None, 'not_at_rest': why}
    t_pred, state = simulate_open_loop(fp, pres[0], pres[1], None if t_end is None else t_end + z, max_substep,
                                       initial_state=x0 if use_bag else None)
    t_first = float(t_pred[0])
    pred = {'rotation': state[:, 1], 'elongation': state[:, 0]}
    series = {}
    for name, meas in (('rotation', rot), ('elongation', ext)):
        if meas is None:
            res[name] = {'rmsd': None, 'note': f'no measured {name} in the bag'}
            continue
        tm, xm = np.asarray(meas[0], float), np.asarray(meas[1], float)
        m = (tm >= t_pred[0]) & (tm <= t_pred[-1])
        tm, xm = tm[m], xm[m]
        xp = interp(t_pred, pred[name], tm)
        if relative and tm.size:
            xm = xm - float(interp(tm, xm, t_first)) if tm[0] <= t_first else xm - xm[0]
            xp = xp - pred[name][0]
        err = xm - xp
        ok = np.isfinite(err)
        res[name] = {'rmsd': rmsd_normalised(xm, xp), 'measured_source': meas[2],
                     'max_abs_error': float(np.max(np.abs(err[ok]))) if ok.any() else None,
                     'rms_error': float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else None,
                     'measured_max_abs': float(np.max(np.abs(xm[ok]))) if ok.any() else None,
                     'samples': int(ok.sum())}
        series[name] = (tm - z, xm, xp)
    out = output_dir(path, out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {'json': str(out / 'validate.json')}
    if plot:
        try:
            _plot(series, (pres[0] - z, pres[1]), res, out / 'validate.png')
            files['plot'] = str(out / 'validate.png')
        except Exception as exc:  # noqa: BLE001
            res['warnings'].append(f'plot failed: {exc}')
    res['files'] = files
    write_json(out / 'validate.json', res)
    return res


def _plot(series, pres, res, png):
    fig, axes = new_figure(3)
    for ax, name, scale, unit in ((axes[0][0], 'rotation', 1 / DEG, 'Rotation (°)'),
                                  (axes[0][1], 'elongation', 1000.0, 'Elongation (mm)')):
        if name in series:
            t, xm, xp = series[name]
            ax.plot(t, xm * scale, color='C0', lw=1.5, label='measured')
            ax.plot(t, xp * scale, color='C1', ls='--', lw=1.5, label='model (open loop)')
            r = res[name]['rmsd']
            ax.set_title(f'{name}  RMSD {100 * r:.2f} %' if r is not None else name)
            ax.legend(loc='best', fontsize=8)
        else:
            ax.text(0.5, 0.5, f'no measured {name}', ha='center', va='center', transform=ax.transAxes)
        ax.set_ylabel(unit)
    axes[0][2].plot(pres[0], pres[1] / PSI, color='C2', lw=1.2, drawstyle='steps-post', label='model input')
    axes[0][2].set_ylabel('Pressure (psi)')
    axes[0][2].legend(loc='best', fontsize=8)
    for ax in axes[0]:
        ax.set_xlabel('Time (s)')
        ax.grid(True, alpha=0.4)
    fig.suptitle(f'open-loop validation: {res["bag"]}\nparameters: {res["params_source"]}', fontsize=9)
    fig.tight_layout()
    save_figure(fig, png)


def format_validate(res: dict) -> str:
    lines = [f'bag: {res["bag"]}', f'model parameters: {res["params_source"]}',
             f'driven by: {res.get("pressure_source")} (zero-order hold)']
    ini = res.get('initial_state') or {}
    if ini.get('used') == 'bag':
        st = ini['state']
        lines.append(f'initial state: from the bag ({ini["mode"]}; '
                     + ('; '.join(ini['not_at_rest']) if ini['not_at_rest'] else 'as asked')
                     + f'): s = {1e3 * st[0]:.4g} mm, φ = {math.degrees(st[1]):.4g}°, '
                     f'ṡ = {1e3 * st[2]:.4g} mm/s, φ̇ = {math.degrees(st[3]):.4g}°/s')
    elif ini:
        lines.append(f'initial state: at rest (static equilibrium of the first pressure; {ini["mode"]})')
    for name, scale, unit in (('rotation', 1 / DEG, '°'), ('elongation', 1000.0, 'mm')):
        r = res.get(name) or {}
        if r.get('rmsd') is None:
            lines.append(f'{name:<10} -  ({r.get("note", "")})')
        else:
            lines.append(f'{name:<10} RMSD {100 * r["rmsd"]:6.2f} %  (Eq. 6.3), '
                         f'max error {r["max_abs_error"] * scale:.3g} {unit}'
                         f' of max |measured| {r["measured_max_abs"] * scale:.3g} {unit}')
    for w in res.get('warnings', []):
        lines.append(f'warning: {w}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free validate', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='run directory or bag')
    ap.add_argument('--params', help='parameter set name, FILE.yaml or FILE.yaml:SET (default: from the bag)')
    ap.add_argument('--out', help='output directory (default: the run directory)')
    ap.add_argument('--absolute', action='store_true', help='compare absolute values, not changes from the start')
    ap.add_argument('--max-substep', type=float, default=1e-4, help='RK4 substep, s (default 1e-4)')
    ap.add_argument('--t-end', type=float, help='validate only up to this experiment time, s')
    ap.add_argument('--initial-state', choices=INITIAL_STATES, default='auto',
                    help='where the model starts: bag (rotation, extension and their rates from the bag\'s '
                         'first samples), rest (static equilibrium of the first pressure) or auto (default: '
                         'bag when the bag does not start at rest, e.g. free vibration; else rest)')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--no-plot', action='store_true')
    a = ap.parse_args(argv)
    try:
        res = validate_bag(a.bag, a.params, a.out, plot=not a.no_plot, relative=not a.absolute,
                           max_substep=a.max_substep, t_end=a.t_end, initial_state=a.initial_state)
    except (BagError, ParamsError, OSError) as exc:
        print(f'validate: {exc}', file=sys.stderr)
        return 1
    except (ValueError, RuntimeError) as exc:  # model domain errors, solver problems
        print(f'validate: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(clean_json(res), indent=1) if a.json else format_validate(res))
    return 0


if __name__ == '__main__':
    sys.exit(main())
