"""
Wait, with a bound, until a node's publishers and subscriptions are matched.

DDS drops messages published before the peer is discovered, so a node that must not lose
its first messages calls :func:`wait_for_peers` before publishing.
"""

import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription

DEFAULT_PERIOD = 0.05


def unmatched(entities, min_peers=1):
    """
    Return the entities that have fewer than `min_peers` matched peers.

    Parameters
    ----------
    entities : iterable of Publisher or Subscription
        Entities to check.
    min_peers : int
        Matched subscriptions a publisher needs (publishers a subscription needs).

    Returns
    -------
    list of str
        One description per unmatched entity, e.g. ``"publisher on '/ring/a' (0 of 1
        subscriptions)"``.

    Raises
    ------
    TypeError
        If an entity is neither a Publisher nor a Subscription.

    """
    missing = []
    for entity in entities:
        if isinstance(entity, Publisher):
            count, kind, peer = entity.get_subscription_count(), 'publisher', 'subscriptions'
        elif isinstance(entity, Subscription):
            count, kind, peer = entity.get_publisher_count(), 'subscription', 'publishers'
        else:
            raise TypeError(f'not a Publisher or Subscription: {entity!r}')
        if count < min_peers:
            missing.append(
                f"{kind} on '{entity.topic_name}' ({count} of {min_peers} {peer})")
    return missing


def wait_for_peers(node, entities, timeout, executor=None, min_peers=1,
                   period=DEFAULT_PERIOD):
    """
    Spin until every publisher and subscription in `entities` has a matched peer.

    Matching happens in DDS threads; spinning meanwhile (bounded ``spin_once`` calls) keeps
    the node's callbacks served while waiting.

    Parameters
    ----------
    node : rclpy.node.Node
        Node owning the entities.
    entities : iterable of Publisher or Subscription
        What must be matched.
    timeout : float
        Seconds before giving up.
    executor : rclpy.executors.Executor, optional
        Executor to spin. If omitted, the node's executor if it has one, else
        ``rclpy.spin_once(node)`` (the global executor).
    min_peers : int
        Peers each entity needs.
    period : float
        Upper bound of each ``spin_once`` wait, in seconds.

    Returns
    -------
    float
        Seconds it took.

    Raises
    ------
    TimeoutError
        If some entity is still unmatched after `timeout`; the message names its topic.
    rclpy.executors.ExternalShutdownException
        If the node's context is shut down (e.g. SIGINT) while waiting.

    """
    entities = list(entities)
    executor = executor if executor is not None else node.executor
    start = time.monotonic()
    deadline = start + timeout
    while True:
        missing = unmatched(entities, min_peers)
        if not missing:
            return time.monotonic() - start
        if not node.context.ok():
            raise ExternalShutdownException()
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(
                f'{node.get_name()}: no peer within {timeout:g} s for ' + '; '.join(missing))
        wait = min(period, remaining)
        if executor is None:
            rclpy.spin_once(node, timeout_sec=wait)
        else:
            executor.spin_once(timeout_sec=wait)
