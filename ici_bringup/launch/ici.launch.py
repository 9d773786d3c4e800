"""ros2 launch ici_bringup ici.launch.py [params_file:=...] [namespace:=...] [use_sim_time:=true] [managed:=true].

A full ROS 2 install only (launch is not among the PyPI wheels; ``ici-bringup`` does the same
without it). ``managed:=true`` runs the lifecycle executables (``ici_localizer_managed``,
``ici_selfcalib_managed``) and drives each through configure, then activate once inactive, as
``ici-bringup --managed`` does.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition, UnlessCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.parameter_descriptions import ParameterValue
from lifecycle_msgs.msg import Transition

PACKAGES = ('ici_localizer', 'ici_selfcalib')


def managed_node(package: str, namespace, parameters, managed) -> list:
    """The lifecycle node, a configure request at start, and activate once it is inactive."""
    node = LifecycleNode(package=package, executable=f'{package}_managed', name=package, namespace=namespace,
                         parameters=parameters, output='screen', condition=IfCondition(managed))

    def transition(transition_id: int, **condition) -> EmitEvent:
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition_id),
                         **condition)

    activate = RegisterEventHandler(OnStateTransition(target_lifecycle_node=node, start_state='configuring',
                                                      goal_state='inactive',
                                                      entities=[transition(Transition.TRANSITION_ACTIVATE)]),
                                    condition=IfCondition(managed))
    configure = transition(Transition.TRANSITION_CONFIGURE, condition=IfCondition(managed))
    return [node, activate, configure]


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory('ici_bringup'), 'config', 'ici.yaml')
    params = LaunchConfiguration('params_file')
    namespace = LaunchConfiguration('namespace')
    managed = LaunchConfiguration('managed')
    sim_time = {'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)}
    actions = [
        DeclareLaunchArgument('params_file', default_value=default_params),
        DeclareLaunchArgument('namespace', default_value='', description='namespace of both nodes'),
        DeclareLaunchArgument('use_sim_time', default_value='false', description='follow /clock (bag replay)'),
        DeclareLaunchArgument('managed', default_value='false', description='lifecycle nodes, configured and activated'),
    ]
    for package in PACKAGES:
        actions.append(Node(package=package, executable=package, name=package, namespace=namespace,
                            parameters=[params, sim_time], output='screen', condition=UnlessCondition(managed)))
        actions += managed_node(package, namespace, [params, sim_time], managed)
    return LaunchDescription(actions)
