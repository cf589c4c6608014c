"""Network reach of a bench graph: one setting, resolved without rclpy.

A bench graph is localhost-only by default (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
The one place to widen it is ``--peers HOST,...`` / ``--network subnet`` (and ``--domain N``)
on ``./free launch``, ``./free experiment`` and ``./free console``, or a ``network:`` section
of the graph config (``{peers: [HOST, ...]}``, ``{range: subnet}``, ``{domain: N}``); a flag
wins over the config, the config over the environment (``ROS_AUTOMATIC_DISCOVERY_RANGE``,
``ROS_STATIC_PEERS``, ``ROS_DOMAIN_ID`` as a user exported them), that over the default.

* ``localhost`` — discovery on this host only (no multicast; a peer cannot find it).
* ``peers``     — localhost range plus unicast discovery of the named hosts
  (``ROS_STATIC_PEERS``): the rig names the operator host and vice versa.
* ``subnet``    — multicast discovery on every interface's subnet: anyone there on the
  same domain finds the graph.

:func:`resolve` gives a :class:`Reach`; :func:`apply` writes it into an environment (the
front end's ``os.environ`` before it initialises rclpy, so its node processes inherit it);
:meth:`Reach.describe` is the one line a front end prints.  Discovery is not access
control (docs/deployment.md): a host that names the rig as its own static peer, or any
host of the subnet in ``subnet`` range, receives its data and can publish to it.
"""
from __future__ import annotations

import ipaddress
import os
import re
from collections.abc import Mapping, MutableMapping
from dataclasses import dataclass

RANGE_ENV, PEERS_ENV, DOMAIN_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS', 'ROS_DOMAIN_ID'
# ROS 2 on Linux: domains 0-101 leave the ephemeral port range alone (ROS 2 docs, "The ROS_DOMAIN_ID")
DOMAIN_MAX = 101
_LABEL = r'[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?'
_HOST = re.compile(rf'^(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*$')


class NetworkError(ValueError):
    """A network setting that cannot be used (one line, exit code 2)."""


@dataclass(frozen=True)
class Reach:
    mode: str                    # 'localhost' | 'peers' | 'subnet'
    peers: tuple[str, ...] = ()
    domain: int | None = None    # None: the environment's (or rclpy's default, 0)
    source: str = 'default'      # where the range came from: flag, config, environment, default

    def env(self) -> dict[str, str | None]:
        """Variables to set (None: to remove)."""
        out: dict[str, str | None] = {
            RANGE_ENV: 'SUBNET' if self.mode == 'subnet' else 'LOCALHOST',
            PEERS_ENV: ';'.join(self.peers) if self.mode == 'peers' else None}
        if self.domain is not None:
            out[DOMAIN_ENV] = str(self.domain)
        return out

    def describe(self, env: Mapping[str, str] | None = None) -> str:
        env = os.environ if env is None else env
        dom = self.domain if self.domain is not None else env.get(DOMAIN_ENV) or '0'
        what = {'localhost': 'localhost only',
                'peers': f'localhost + static peers {", ".join(self.peers)}',
                'subnet': 'whole subnet (multicast discovery: any host there on this domain finds the graph)'}
        vars_ = ', '.join(f'{k}={v}' for k, v in self.env().items() if v is not None and k != DOMAIN_ENV)
        return f'network: {what[self.mode]}, ROS_DOMAIN_ID={dom} ({vars_}; from the {self.source})'


def parse_peers(value) -> tuple[str, ...]:
    """``'a,b'`` / ``'a;b'`` / ``['a', 'b']`` → host names or IP addresses, checked."""
    if isinstance(value, str):
        items = [p.strip() for p in re.split(r'[,;]', value)]
    elif isinstance(value, (list, tuple)):
        items = [str(p).strip() if isinstance(p, str) else p for p in value]
    else:
        raise NetworkError(f'peers must be HOST,HOST,... or a list of hosts, got {value!r}')
    hosts = []
    for h in items:
        if not isinstance(h, str) or not h:
            raise NetworkError(f'peers: empty or non-text host in {value!r}')
        try:
            ipaddress.ip_address(h)
        except ValueError:
            if not _HOST.match(h):
                raise NetworkError(f'peers: {h!r} is neither an IP address nor a host name') from None
        if h not in hosts:
            hosts.append(h)
    if not hosts:
        raise NetworkError('peers: no host given')
    return tuple(hosts)


def parse_domain(value) -> int:
    if isinstance(value, bool):
        raise NetworkError(f'domain must be an integer 0-{DOMAIN_MAX}, got {value!r}')
    try:
        d = int(str(value).strip()) if not isinstance(value, int) else value
    except ValueError:
        raise NetworkError(f'domain must be an integer 0-{DOMAIN_MAX}, got {value!r}') from None
    if not 0 <= d <= DOMAIN_MAX:
        raise NetworkError(f'domain must be an integer 0-{DOMAIN_MAX}, got {value!r}')
    return d


NETWORK_KEYS = ('peers', 'range', 'domain')


def check_section(section) -> str | None:
    """Why a graph config's ``network:`` section is unusable (None: fine)."""
    try:
        from_section(section)
    except NetworkError as exc:
        return str(exc)
    return None


def from_section(section) -> tuple[str | None, tuple[str, ...], int | None]:
    """(range, peers, domain) of a ``network:`` section; range None when not given."""
    if section is None:
        return None, (), None
    if not isinstance(section, Mapping):
        raise NetworkError(f'must be a mapping with {", ".join(NETWORK_KEYS)}, got {section!r}')
    unknown = sorted(set(section) - set(NETWORK_KEYS))
    if unknown:
        raise NetworkError(f'unknown key {unknown[0]!r} (keys: {", ".join(NETWORK_KEYS)})')
    rng = section.get('range')
    if rng is not None and str(rng).lower() not in ('localhost', 'subnet'):
        raise NetworkError(f"range must be 'localhost' or 'subnet', got {rng!r}")
    peers = parse_peers(section['peers']) if section.get('peers') not in (None, [], '') else ()
    rng = str(rng).lower() if rng is not None else None
    if peers and rng == 'subnet':
        raise NetworkError('give peers or range: subnet, not both (subnet already reaches every host there)')
    dom = parse_domain(section['domain']) if section.get('domain') is not None else None
    return rng, peers, dom


def resolve(peers: str | None = None, network: str | None = None, domain=None,
            section: Mapping | None = None, env: Mapping[str, str] | None = None) -> Reach:
    """The reach of a front end: flags (``peers``, ``network``, ``domain``), else the graph
    config's ``network:`` section, else the environment, else localhost only."""
    env = os.environ if env is None else env
    if peers is not None and network is not None and network.lower() != 'localhost':
        raise NetworkError('--peers and --network subnet exclude each other (subnet already reaches every host there)')
    if network is not None and network.lower() not in ('localhost', 'subnet'):
        raise NetworkError(f"--network must be 'localhost' or 'subnet', got {network!r}")
    dom = parse_domain(domain) if domain is not None else None
    s_range, s_peers, s_dom = from_section(section)
    if dom is None:
        dom = s_dom
    if peers is not None:
        return Reach('peers', parse_peers(peers), dom, 'command line')
    if network is not None:
        return Reach(network.lower(), (), dom, 'command line')
    if s_peers:
        return Reach('peers', s_peers, dom, 'graph config')
    if s_range is not None:
        return Reach(s_range, (), dom, 'graph config')
    e_range = (env.get(RANGE_ENV) or '').strip().upper()
    e_peers = (env.get(PEERS_ENV) or '').strip()
    if e_range in ('SUBNET',):
        return Reach('subnet', (), dom, 'environment')
    if e_range in ('OFF', 'SYSTEM_DEFAULT'):
        raise NetworkError(f'{RANGE_ENV}={e_range} in the environment: the bench knows localhost, '
                           'static peers and subnet (unset it, or use --network / --peers)')
    if e_peers:
        try:
            return Reach('peers', parse_peers(e_peers), dom, 'environment')
        except NetworkError as exc:
            raise NetworkError(f'{PEERS_ENV} in the environment: {exc}') from None
    return Reach('localhost', (), dom, 'environment' if e_range == 'LOCALHOST' else 'default')


def apply(reach: Reach, env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Write ``reach`` into ``env`` (default ``os.environ``)."""
    env = os.environ if env is None else env
    for k, v in reach.env().items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def add_arguments(ap) -> None:
    """``--peers``, ``--network``, ``--domain`` on a front end's argparse parser."""
    g = ap.add_argument_group('network reach (default: localhost only; docs/deployment.md)')
    g.add_argument('--peers', metavar='HOST,...', help='also discover these hosts (ROS_STATIC_PEERS, '
                   'unicast): the rig names the operator host and the operator host the rig')
    g.add_argument('--network', choices=['localhost', 'subnet'],
                   help='discovery range: localhost (default) or subnet (multicast: every host there)')
    g.add_argument('--domain', metavar='N', help=f'ROS_DOMAIN_ID, 0-{DOMAIN_MAX} (default: the environment\'s, else 0)')


def setup(args, section: Mapping | None = None, env: MutableMapping[str, str] | None = None,
          say=print) -> Reach:
    """A front end's network setting: resolve the flags (and the config's section), write it
    into the environment, print the one line.  Raises :class:`NetworkError`."""
    env = os.environ if env is None else env
    reach = resolve(getattr(args, 'peers', None), getattr(args, 'network', None), getattr(args, 'domain', None),
                    section, env)
    apply(reach, env)
    say(reach.describe(env))
    return reach


def rtps_ports(domain: int, participant: int = 0) -> dict[str, int]:
    """UDP ports of a domain per the DDS-RTPS specification's default mapping (PB=7400,
    DG=250, PG=2, d0=0, d1=10, d2=1, d3=11), as used by Fast DDS: what a host firewall opens."""
    base = 7400 + 250 * int(domain)
    return {'discovery_multicast': base, 'user_multicast': base + 1,
            'discovery_unicast': base + 10 + 2 * participant, 'user_unicast': base + 11 + 2 * participant}
