"""Which skill-server addresses RegisterSkillServer may make the executive dial.

Patterns (`--allow-skill-server`, repeatable):
- `HOST:PORT`, `HOST:LOW-HIGH` or `HOST:*`, and a bare `HOST` for any port;
- HOST is an IP address, a CIDR network (`10.1.0.0/16`, `[fd00::/8]`), or a DNS name
  (`skills-basic`, `*.cell.example`: one or more leading labels);
- an address with a scheme (`unix:/run/s.sock`, `unix-abstract:NAME`, `ipv4:...`,
  `dns:...`) matches only when listed exactly.
Names are matched as written, never resolved (resolving is a connection attempt of its own,
and a name's addresses can change); an IP literal matches only networks.
The default is the configured --skill-server addresses plus loopback (127.0.0.0/8, ::1,
localhost). Explicit patterns replace loopback; configured addresses stay allowed.
The check runs before the registry sees the address: a refused one is never dialed.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Iterable
from dataclasses import dataclass

Network = ipaddress.IPv4Network | ipaddress.IPv6Network

_LABEL = re.compile(r"^(?!-)[a-z0-9-]{1,63}(?<!-)$")
_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:")
_QUOTED = 80  # characters of an address quoted back


class PatternError(ValueError):
    """A --allow-skill-server pattern is malformed; the message quotes it."""


@dataclass(frozen=True)
class _Pattern:
    text: str
    exact: str = ""  # a scheme address, matched as is
    network: Network | None = None
    name: str = ""  # a DNS name, "*.suffix" for a wildcard
    low: int = 0
    high: int = 65535

    def matches(self, host: str, port: int, address: str) -> bool:
        if self.exact:
            return address == self.exact
        if not self.low <= port <= self.high:
            return False
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            return self._matches_name(host.lower())
        return (
            self.network is not None and ip.version == self.network.version and (ip in self.network)
        )

    def _matches_name(self, name: str) -> bool:
        if not self.name:
            return False
        if self.name.startswith("*."):
            return name.endswith(self.name[1:]) and len(name) > len(self.name) - 1
        return name == self.name


def _ports(text: str, spec: str) -> tuple[int, int]:
    if spec == "*":
        return 0, 65535
    low, _, high = spec.partition("-")
    if not low.isdigit() or (high and not high.isdigit()):
        raise PatternError(f"--allow-skill-server {text!r}: the port must be N, N-M or *")
    first, last = int(low), int(high or low)
    if not 1 <= first <= last <= 65535:
        raise PatternError(f"--allow-skill-server {text!r}: ports must be 1..65535, low first")
    return first, last


def _host_pattern(text: str, host: str, ports: tuple[int, int]) -> _Pattern:
    try:
        network = ipaddress.ip_network(host, strict=False)
    except ValueError:
        pass
    else:
        return _Pattern(text, network=network, low=ports[0], high=ports[1])
    name = host.lower()
    labels = name.split(".")
    if labels[0] == "*":
        labels = labels[1:]
    if not labels or not all(_LABEL.match(label) for label in labels):
        raise PatternError(
            f"--allow-skill-server {text!r}: expected an IP, a CIDR network or a DNS name"
        )
    return _Pattern(text, name=name, low=ports[0], high=ports[1])


def parse_pattern(text: str) -> _Pattern:
    """One --allow-skill-server pattern; PatternError quoting it when malformed."""
    text = text.strip()
    if not text:
        raise PatternError("--allow-skill-server: an empty pattern")
    if _SCHEME.match(text) and not _is_host_port(text):
        return _Pattern(text, exact=text)
    try:  # a bare address or network: any port ('::1', 'fd00::/8', '10.0.0.0/8')
        return _Pattern(text, network=ipaddress.ip_network(text, strict=False))
    except ValueError:
        pass
    if text.startswith("["):
        host, bracket, rest = text[1:].partition("]")
        if not bracket or (rest and not rest.startswith(":")):
            raise PatternError(f"--allow-skill-server {text!r}: expected [IPV6]:PORT")
        return _host_pattern(text, host, _ports(text, rest[1:]) if rest else (0, 65535))
    host, colon, spec = text.rpartition(":")
    if not colon:
        return _host_pattern(text, text, (0, 65535))
    return _host_pattern(text, host, _ports(text, spec))


_PORT_SPEC = re.compile(r"^(\d+(-\d+)?|\*)$")


def _is_host_port(text: str) -> bool:
    """'name:50052' looks like a scheme ('name:') but is a host and a port."""
    host, _, port = text.rpartition(":")
    return ":" not in host and _PORT_SPEC.match(port) is not None


LOOPBACK = ("127.0.0.0/8", "::1", "localhost")


class Allowlist:
    """The patterns in force; `refusal(address)` says why an address may not be dialed."""

    def __init__(self, patterns: Iterable[str] = (), configured: Iterable[str] = ()) -> None:
        given = list(patterns)
        self.patterns = [parse_pattern(p) for p in [*(given or LOOPBACK), *configured]]

    def refusal(self, address: str) -> str | None:
        """None when `address` may be dialed, else a sentence for PERMISSION_DENIED.

        An address that is not HOST:PORT (nor a scheme address) is left to the registry,
        which names the expected format; it is never dialed either."""
        for pattern in self.patterns:
            if pattern.exact and address == pattern.exact:
                return None
        split = _split(address)
        if split is not None:
            host, port = split
            if any(p.matches(host, port, address) for p in self.patterns):
                return None
        elif not _SCHEME.match(address) or _is_host_port(address):
            return None  # malformed HOST:PORT: the registry answers INVALID_ARGUMENT
        shown = address if len(address) <= _QUOTED else address[:_QUOTED] + "..."
        allowed = ", ".join(p.text for p in self.patterns[:8])
        more = "" if len(self.patterns) <= 8 else f" and {len(self.patterns) - 8} more"
        return (
            f"skill server address {shown!r} is not in the executive's allowlist "
            f"({allowed}{more}); start it with --allow-skill-server PATTERN to allow it"
        )


def _split(address: str) -> tuple[str, int] | None:
    """(host, port) of HOST:PORT or [IPV6]:PORT; None for a scheme address or garbage."""
    host, colon, port = address.rpartition(":")
    if not colon or not port.isdigit() or not 1 <= int(port) <= 65535 or not host:
        return None
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        return None  # 'ipv4:1.2.3.4:5', 'dns:name:5': a scheme, only exact patterns
    if any(c.isspace() or c in "/@" for c in host):
        return None
    return host, int(port)


# Address schemes gRPC dials; one of them is used only when listed exactly (explicitly_allowed).
DIALABLE_SCHEMES = ("unix", "unix-abstract", "ipv4", "ipv6", "dns")


def scheme_of(address: str) -> str:
    """The scheme of a scheme address ('unix' of 'unix:/run/s.sock'), '' for HOST:PORT."""
    if not _SCHEME.match(address) or _is_host_port(address) or address.startswith("["):
        return ""
    return address.split(":", 1)[0].lower()


_current = Allowlist()


def configure(allowlist: Allowlist) -> None:
    """The allowlist of this executive (one per process; set at start)."""
    global _current
    _current = allowlist


def skill_server_refusal(address: str) -> str | None:
    """Why RegisterSkillServer may not dial `address` (None: it may)."""
    return _current.refusal(address)


def explicitly_allowed(address: str) -> bool:
    """True when `address` is a scheme address listed exactly in the allowlist in force
    (`--allow-skill-server unix:/run/s.sock`, or a --skill-server address): the registry
    then dials it as it is instead of requiring HOST:PORT."""
    return bool(scheme_of(address)) and any(p.exact == address for p in _current.patterns)
