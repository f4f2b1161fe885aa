"""
The three things that ofc needs from rclpy and that rclpy offers no public API for.

Each is one small function here, so that an rclpy release that changes them breaks one place,
and ``test/test_rclpy_compat.py`` fails loudly with the name of what changed:

- the parameter overrides a node was given (``--params-file``, ``-p``), to reject the names
  that it does not know: rclpy keeps them in ``Node._parameter_overrides``; the public
  ``automatically_declare_parameters_from_overrides`` would declare them all as writable
  parameters that change nothing;
- the error that rcl raises when a publish fails (a full KEEP_ALL writer): rclpy raises
  ``rclpy._rclpy_pybind11.RCLError`` and exports it only through ``rclpy.impl``;
- taking every message that waits in a subscription without an executor (the recorder's
  polling), with the time the middleware received it: ``Subscription.handle.take_message``.
"""

from rclpy.impl.implementation_singleton import rclpy_implementation


class RclpyChanged(RuntimeError):
    """rclpy no longer has an internal that ofc relies on: see ofc_nodes/rclpy_compat.py."""


def _missing(what, error):
    return RclpyChanged(f'rclpy changed: {what} is gone ({error}); update '
                        'ofc_nodes/rclpy_compat.py')


def parameter_overrides(node):
    """
    Return the parameter values that the command line and parameter files gave a node.

    Parameters
    ----------
    node : rclpy.node.Node
        The node, just created.

    Returns
    -------
    dict
        Values by parameter name, whether or not the node declared them.

    """
    try:
        overrides = node._parameter_overrides
    except AttributeError as error:
        raise _missing('Node._parameter_overrides', error) from None
    return {name: parameter.value for name, parameter in overrides.items()}


def rcl_error_type():
    """Return the exception class that rclpy raises when rcl fails (a publish, a take)."""
    try:
        return rclpy_implementation.RCLError
    except AttributeError as error:
        raise _missing('rclpy_implementation.RCLError', error) from None


def take_waiting(subscription, received=False):
    """
    Yield every message waiting in a subscription, without an executor.

    Parameters
    ----------
    subscription : rclpy.subscription.Subscription
        The subscription (raw or not: the items are what its callback would get).
    received : bool
        Yield ``(message, received_ns)``: with the time the middleware received it [ns, the
        system clock], from its message info (``None`` if the middleware does not give one).

    Yields
    ------
    object
        The messages, oldest first.

    """
    handle = subscription.handle
    try:
        take = handle.take_message
    except AttributeError as error:
        raise _missing('Subscription.handle.take_message', error) from None
    with handle:
        taken = take(subscription.msg_type, subscription.raw)
        while taken is not None:
            if not received:
                yield taken[0]
            else:
                try:
                    stamp = taken[1]['received_timestamp']
                except (TypeError, KeyError, IndexError) as error:
                    raise _missing('the received_timestamp of take_message', error) from None
                yield taken[0], stamp or None
            taken = take(subscription.msg_type, subscription.raw)
