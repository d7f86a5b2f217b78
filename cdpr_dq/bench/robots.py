"""The robot a bench option names: a shipped robot file by its name, or a parameter file."""

from cdpr_dq.cli.errors import CliError


def robot_named(name: str, option: str = '--robot'):
    """
    Return the CableRobot ``name`` gives, or raise CliError naming ``option`` and the problem.

    ``name`` is a shipped robot (``cogiro`` or ``cogiro.yaml``, from ``config/``) or the path
    of a robot parameter file (anything with a ``/``). Unknown keys are an error, as for the
    nodes and the CLI.
    """
    from cdpr_dq.model.robot import CableRobot, RobotConfigError
    from cdpr_dq.resources import config_path
    try:
        if '/' in name:
            path = name
        else:
            path = config_path(name if name.endswith('.yaml') else f'{name}.yaml')
        return CableRobot.from_yaml(path, strict=True)
    except (OSError, ValueError, RobotConfigError) as error:
        raise CliError(f'{option} {name}: {error}') from None
