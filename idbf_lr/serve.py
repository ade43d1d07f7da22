"""LeRobot's asynchronous policy server, serving filtered policies: ``idbf-lr serve``.

Where this sits: checkpoint -> **server** -> robot client -> robot. LeRobot 0.4.4's policy server
(``lerobot.async_inference.policy_server``) loads only the types in its ``SUPPORTED_POLICIES`` list and imports
no plugins, so it refuses ``safety_filtered``. ``serve`` imports this package's policy types, adds
``safety_filtered`` to that list and runs LeRobot's own server (``FilteredPolicyServer``, its one change: a
filtered policy is loaded with the robot's features the client sends, as ``lerobot-record`` loads it with the
dataset's, so the filter reads the robot's camera and is checked against it). The robot client is LeRobot's,
unchanged: ``python -m lerobot.async_inference.robot_client --policy_type=safety_filtered
--pretrained_name_or_path=<wrapped checkpoint> ...``. The server asks the policy for chunks
(``SafetyFilteredPolicy.predict_action_chunk``: docs/filtering.md, "Whole action chunks").

Needs LeRobot's gRPC dependency (``pip install -e ".[serve]"``).
"""

from __future__ import annotations

import functools
import pickle  # nosec: LeRobot's server protocol pickles its policy instructions

FILTERED_TYPE = "safety_filtered"


def allow_filtered_policies() -> list[str]:
    """Register this package's policy types with LeRobot and add ``safety_filtered`` to the policy server's
    ``SUPPORTED_POLICIES`` (the list object its server checks); returns that list. A one-line
    ``RuntimeError`` when LeRobot's gRPC dependency is missing."""
    try:
        import grpc  # noqa: F401
    except ImportError as error:
        raise RuntimeError(
            "LeRobot's policy server needs grpcio: pip install -e '.[serve]' (LeRobot's lerobot[async] extra)"
        ) from error
    from lerobot.async_inference import constants

    import lerobot_policy_idbf  # noqa: F401  (registers safety_filtered and the idbf types)

    if FILTERED_TYPE not in constants.SUPPORTED_POLICIES:
        constants.SUPPORTED_POLICIES.append(FILTERED_TYPE)
    return constants.SUPPORTED_POLICIES


@functools.cache
def filtered_policy_server_class() -> type:
    """``FilteredPolicyServer``, LeRobot's ``PolicyServer`` with ``safety_filtered`` allowed (built once)."""
    allow_filtered_policies()
    from lerobot.async_inference.policy_server import PolicyServer

    from idbf_lr.filters.modeling_safety_filtered import loading_for_robot

    class FilteredPolicyServer(PolicyServer):
        """LeRobot's ``PolicyServer``; a ``safety_filtered`` policy is loaded, once, with the client's robot
        features (``loading_for_robot`` around LeRobot's own ``from_pretrained(path)``): the filter reads the
        robot's camera, and a camera or action size that does not fit is a one-line ``ValueError``."""

        def SendPolicyInstructions(self, request, context):  # noqa: N802  (gRPC's name)
            specs = pickle.loads(request.data)  # nosec: what LeRobot's server unpickles
            filtered = getattr(specs, "policy_type", None) == FILTERED_TYPE
            features = dict(specs.lerobot_features) if filtered and specs.lerobot_features else None
            with loading_for_robot(features):
                return super().SendPolicyInstructions(request, context)

    return FilteredPolicyServer


def serve(argv: list[str]) -> None:
    """Run the server until interrupted, as LeRobot's ``policy_server.serve`` runs its own; ``argv``: LeRobot's
    ``PolicyServerConfig`` flags (``--host``, ``--port``, ``--fps``, ``--inference_latency``,
    ``--obs_queue_timeout``)."""
    server_class = filtered_policy_server_class()
    from concurrent import futures

    import draccus
    import grpc
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.transport import services_pb2_grpc

    try:
        config = draccus.parse(PolicyServerConfig, args=argv)
    except draccus.utils.ParsingError as error:  # a value PolicyServerConfig refuses: its own message
        raise ValueError(str(error.__cause__ or error)) from error
    policy_server = server_class(config)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(policy_server, server)
    server.add_insecure_port(f"{config.host}:{config.port}")
    policy_server.logger.info(
        f"PolicyServer (safety_filtered allowed) started on {config.host}:{config.port}"
    )
    server.start()
    try:
        server.wait_for_termination()
    finally:
        server.stop(grace=None)


__all__ = ["FILTERED_TYPE", "allow_filtered_policies", "filtered_policy_server_class", "serve"]
