"""Joining a Ray cluster for the decomposition's batches (``--ray``, ``TAS_SOLVER__RAY_ADDRESS``).

An address is ``local`` (start a Ray instance owned by this process, one CPU per core it may
use: for trying Ray on one machine), ``auto`` (join the cluster that ``ray start`` made on
this machine) or ``host:port`` (join a remote head). ``connect`` joins (``join``) and returns the
``solver.ray_batches.RayPlacement`` that ``JointIRLDetector(placement=...)`` takes; the nodes
of a cluster need this package installed as the driver has it (the actors import ``solver``).
Nothing here imports Ray before ``connect`` is called, so without ``--ray`` Ray is never
imported (and need not be installed).
"""

from __future__ import annotations

import re
import socket
from typing import Any

LOCAL, AUTO = "local", "auto"
_HOST_PORT = re.compile(r"^(ray://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


class ClusterError(RuntimeError):
    """The cluster at an address cannot be used (not installed, not reachable); the message
    names the address."""


def check_address(address: str) -> str:
    """``address`` when it is ``local``, ``auto`` or host:port; ValueError otherwise."""
    if address in (LOCAL, AUTO) or _HOST_PORT.match(address):
        return address
    raise ValueError(f"expected 'local', 'auto' or host:port, got {address!r}")


def join(address: str) -> None:
    """Join (or, for ``local``, start) the Ray cluster at ``address`` (once per process).

    Raises ClusterError naming the address when Ray is not installed or the cluster cannot
    be reached."""
    check_address(address)
    try:
        import ray
    except ImportError:
        raise ClusterError(
            f"--ray {address}: Ray is not installed (pip install -e '.[ray]')"
        ) from None
    if not ray.is_initialized():
        _answers(address)
        try:
            if address == LOCAL:
                from solver.decompose import available_cores

                ray.init(  # a new instance even where `ray start` runs one
                    address="local",
                    num_cpus=available_cores(),
                    include_dashboard=False,
                    log_to_driver=False,
                )
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError, TimeoutError) as e:
            raise ClusterError(f"the Ray cluster at {address!r} cannot be reached: {e}") from e


def _answers(address: str, timeout_s: float = 5.0) -> None:
    """A host:port head accepts a TCP connection within ``timeout_s`` (Ray itself retries a
    silent address for minutes); ClusterError naming it otherwise."""
    if address in (LOCAL, AUTO):
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ClusterError(f"the Ray cluster at {address!r} cannot be reached: {e}") from None


def connect(address: str) -> Any:
    """``join`` the cluster at ``address``; the ``RayPlacement`` of its actors (one per CPU).
    Raises ClusterError naming the address."""
    join(address)
    from solver.ray_batches import ClusterLostError, RayPlacement

    try:
        return RayPlacement()
    except ClusterLostError as e:
        raise ClusterError(f"the Ray cluster at {address!r} has no usable actors: {e}") from e


def describe(placement: Any, address: str) -> dict[str, Any]:
    """The cluster a placement runs on: backend, address, nodes, CPUs, actors."""
    return {
        "backend": str(placement.name),
        "address": address,
        "nodes": int(placement.nodes),
        "cpus": float(placement.cpus),
        "actors": len(placement.actors),
    }


def is_cluster_lost(e: BaseException) -> bool:
    """Whether ``e`` is the solver's lost-cluster error (without importing Ray to ask)."""
    return type(e).__name__ == "ClusterLostError" and type(e).__module__ == "solver.ray_batches"
