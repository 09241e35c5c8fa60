"""The one place the package connects to Ray (private; the benchmark's ``Runner`` and ``agents/sweep.py``'s
jobs use it), so that the address rule and the options are written once."""

from __future__ import annotations


def connect(address: str, workers: int, *, log_to_driver: bool = True) -> None:
    """``ray.init`` once per process: on the cluster at ``address`` (``HOST:PORT`` of a ``ray start
    --head``, or ``auto``), or for ``address="local"`` on a local instance of ``workers`` CPUs. A later call
    keeps the connection it finds (as ``ignore_reinit_error`` would).

    Args:
        address: the cluster's address, ``auto`` or ``local``.
        workers: the local instance's CPUs (ignored for a cluster, which has its own).
        log_to_driver: print the workers' output here (the sweep's progress lines come that way; the
            benchmark's workers print nothing it reads).
    """
    import ray

    if ray.is_initialized():
        return
    local = address == "local"
    ray.init(
        address=None if local else address,
        num_cpus=workers if local else None,
        include_dashboard=False,
        log_to_driver=log_to_driver,
    )
