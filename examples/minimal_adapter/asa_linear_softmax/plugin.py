"""Registers the ``linear_softmax`` adapter through the ``asa_plugin`` entry point."""

from asa_plugin.plugins import hookimpl


@hookimpl
def asa_register_adapters(register):
    # imported here so that listing plugins stays cheap
    from asa_linear_softmax.adapter import LinearSoftmaxAdapter, LinearSoftmaxParams

    register(
        "linear_softmax",
        LinearSoftmaxAdapter,
        params=LinearSoftmaxParams,
        description="linear softmax high level over skills, REINFORCE (example plugin)",
    )
