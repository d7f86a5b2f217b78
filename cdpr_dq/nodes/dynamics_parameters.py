"""
Node parameters of the platform's mass properties and tension bounds (``cdpr_dq.motion.dynamics``).

The same optional keys as the robot parameter files (docs/algorithms.md "Dynamics and
tensions"), declared by the nodes that need them: ``trajectory_node`` with
``publish_tensions`` and ``sim_node`` with ``dynamics: true``.  :func:`model_from_values`
turns them and the robot geometry into a :class:`cdpr_dq.motion.dynamics.PlatformModel`, raising
ParameterError naming the parameter.
"""

from typing import Any, Mapping

from cdpr_dq.motion.dynamics import PlatformModel
from cdpr_dq.nodes.params import (ROBOT_PARAMETERS, ParameterError, ParameterSpec,
                                  given_values, robot_from_parameters)
from cdpr_dq.model.robot import CableRobot

DYNAMICS_PARAMETERS = (
    ParameterSpec('platform_mass', None, 'Platform mass, kg (with platform_inertia).',
                  read_only=True),
    ParameterSpec('platform_inertia', None, '9 doubles, row-major: inertia about the centre '
                  'of mass, kg m^2, platform frame.', read_only=True),
    ParameterSpec('platform_com', None, 'Centre of mass (x, y, z), m, platform frame; default '
                  'the platform origin.', read_only=True),
    ParameterSpec('actuator_inertia', None, 'Effective no-load mass of the actuators (eq. 83), '
                  'kg: n doubles (diagonal) or n*n row-major; default none.', read_only=True),
    ParameterSpec('gravity', None, 'Gravity (x, y, z), m/s^2, world frame; default '
                  '(0, 0, -9.81).', read_only=True),
    ParameterSpec('min_tension', None, 'Least admissible cable tension, N; default 0.',
                  read_only=True),
    ParameterSpec('max_tension', None, 'Largest admissible cable tension, N; default '
                  'unbounded.', read_only=True),
)


def robot_with_dynamics(values: Mapping[str, Any]) -> CableRobot:
    """
    Return the CableRobot of the geometry and the (optional) dynamics parameters given.

    The mass properties are what the elastic cables need: fk_node's elasto-geometric solve
    balances the platform's weight, and sim_node stretches the cables by the tensions that
    carry it.

    Raises
    ------
    ParameterError
        Naming the parameter that is missing or wrong.

    """
    return robot_from_parameters({**given_values(values, ROBOT_PARAMETERS),
                                  **given_values(values, DYNAMICS_PARAMETERS)})


def model_from_values(values: Mapping[str, Any], robot: CableRobot) -> PlatformModel:
    """
    Return the PlatformModel of ``robot`` with the dynamics parameters of ``values``.

    Raises
    ------
    ParameterError
        Naming the dynamics parameter that is missing or wrong.

    """
    given = given_values(values, DYNAMICS_PARAMETERS)
    if 'platform_mass' not in given:
        raise ParameterError('platform_mass', 'needed (with platform_inertia) for the dynamics')
    full = robot_from_parameters({**robot.to_parameters(), **given})
    try:
        return PlatformModel.from_robot(full)
    except ValueError as error:
        raise ParameterError('platform_inertia', str(error)) from None
