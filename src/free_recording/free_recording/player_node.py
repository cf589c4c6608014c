"""Console script ``player`` (``ros2 run free_recording player BAG [options]``): see free_recording.player."""
import sys


def main(args=None):
    from rclpy.utilities import remove_ros_args

    from free_recording.player import main as play
    argv = remove_ros_args(list(sys.argv if args is None else args))[1:]
    return play(argv)


if __name__ == '__main__':
    sys.exit(main())
