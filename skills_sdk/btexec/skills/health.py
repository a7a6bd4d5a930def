"""`python -m btexec.skills.health`: a container's health probe of its own skill server.

Checks grpc.health.v1 at 127.0.0.1:$SKILL_SERVER_PORT (or the address given) and exits 0 when
SERVING, 1 otherwise, printing one line. The probe speaks TLS when the server does
(BTEXEC_SKILLS_TLS_CERT is set) or a CA is given: it trusts BTEXEC_CA_CERT (the system roots
without it) and presents BTEXEC_CLIENT_CERT/BTEXEC_CLIENT_KEY to a server requiring client
certificates, the same variables a btexec client reads. Health needs no token.
"""

from __future__ import annotations

import argparse
import os
import sys

import grpc
from btexec.skills.tls import TlsConfigError, read_pem
from grpc_health.v1 import health_pb2, health_pb2_grpc


def probe(address: str, timeout: float = 3.0) -> tuple[bool, str]:
    """(serving, one line saying what was seen)."""
    env = os.environ.get
    ca, cert, key = (env(f"BTEXEC_{n}", "") for n in ("CA_CERT", "CLIENT_CERT", "CLIENT_KEY"))
    credentials: grpc.ChannelCredentials | None = None
    if ca or env("BTEXEC_SKILLS_TLS_CERT"):
        try:
            credentials = grpc.ssl_channel_credentials(
                read_pem("BTEXEC_CA_CERT", ca) if ca else None,
                read_pem("BTEXEC_CLIENT_KEY", key) if key else None,
                read_pem("BTEXEC_CLIENT_CERT", cert) if cert else None,
            )
        except TlsConfigError as error:
            return False, f"cannot probe {address}: {error}"
    channel = (
        grpc.secure_channel(address, credentials)
        if credentials is not None
        else grpc.insecure_channel(address)
    )
    with channel:
        try:
            answer = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(), timeout=timeout
            )
        except grpc.RpcError as error:
            return False, f"{address}: {error.code().name}: {error.details()}"
    status = health_pb2.HealthCheckResponse.ServingStatus.Name(answer.status)
    return answer.status == health_pb2.HealthCheckResponse.SERVING, f"{address}: {status}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m btexec.skills.health", description=__doc__)
    port = os.environ.get("SKILL_SERVER_PORT", "50052")
    parser.add_argument("--address", default=f"127.0.0.1:{port}", help="HOST:PORT to check")
    args = parser.parse_args(argv)
    serving, line = probe(args.address)
    print(line)
    return 0 if serving else 1


if __name__ == "__main__":
    sys.exit(main())
