"""Each cell's executive's own word on its health: grpc.health.v1 Check at the address the
executive announced in the record, over the web process's TLS settings (a CA bundle that
trusts every cell's CA, BTEXEC_CA_CERT). Health needs no token.

The record says whether a cell's executive is connected to the database; this says whether
it answers its clients. Both matter: an executive can be up but cut off from PostgreSQL
(riding out an outage), or gone while its last rows still read RUNNING.

One channel per address, kept; a check at most every CHECK_EVERY seconds per address however
many pages watch (the answer is shared), each bounded by CHECK_TIMEOUT.
"""

from __future__ import annotations

from dataclasses import dataclass

import grpc
from btexec.client.credentials import Credentials, CredentialsError
from btexec.server.web.gateway import open_aio_channel
from btexec.server.web.shared_answers import SharedAnswers
from grpc_health.v1 import health_pb2, health_pb2_grpc

CHECK_EVERY = 1.0
CHECK_TIMEOUT = 2.0


@dataclass
class Health:
    status: str  # SERVING, NOT_SERVING, UNREACHABLE, NO_ADDRESS, ...
    detail: str = ""


class FleetHealth:
    def __init__(self, credentials: Credentials) -> None:
        # Health needs no token: the channel carries only the TLS settings.
        self.credentials = Credentials(
            ca_cert=credentials.ca_cert,
            client_cert=credentials.client_cert,
            client_key=credentials.client_key,
        )
        self._channels: dict[str, grpc.aio.Channel] = {}
        self._answers = SharedAnswers(self._check, CHECK_EVERY)

    async def check(self, address: str) -> Health:
        if not address:
            return Health("NO_ADDRESS", "the executive has not announced where it listens")
        return await self._answers.get(address)

    async def _check(self, address: str) -> Health:
        try:
            channel = self._channels.get(address)
            if channel is None:
                channel = self._channels[address] = open_aio_channel(address, self.credentials)
            answer = await health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(), timeout=CHECK_TIMEOUT
            )
            status = health_pb2.HealthCheckResponse.ServingStatus.Name(answer.status)
            found = Health(status)
        except grpc.RpcError as error:
            code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
            details = (error.details() if hasattr(error, "details") else "") or code.name
            found = Health("UNREACHABLE", f"{address}: {details}")
        except CredentialsError as error:
            found = Health("UNREACHABLE", f"{address}: {error}")
        return found

    async def close(self) -> None:
        for channel in self._channels.values():
            await channel.close(grace=0.2)
        self._channels.clear()
