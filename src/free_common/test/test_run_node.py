"""free_common.node_main.run_node, over real processes: exit codes, one-line errors, and a
second Ctrl-C / SIGTERM during shutdown does not cut the shutdown short."""
import signal
import subprocess
import sys
import textwrap
import time

import pytest

NODE = textwrap.dedent('''
    import sys, time
    from rclpy.node import Node
    from free_common.node_main import NodeExit, run_node

    MODE, MARK = sys.argv[1], sys.argv[2]

    class Slow(Node):
        def __init__(self):
            if MODE == 'config':
                raise ValueError('parameter rate=-1 out of range')
            if MODE == 'exit':
                raise NodeExit('bag path exists', code=3)
            super().__init__('slow_exit')
            print('ready', flush=True)

        def on_exit(self):                     # e.g. venting, closing a bag: takes a while
            time.sleep(1.0)
            open(MARK, 'w').write('clean')

    sys.exit(run_node(Slow, 'slow', None))
''')


def _start(tmp_path, mode):
    script = tmp_path / 'node.py'
    script.write_text(NODE)
    return subprocess.Popen([sys.executable, str(script), mode, str(tmp_path / 'mark')],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize('first,second,gap', [(signal.SIGINT, signal.SIGINT, 0.1),
                                              (signal.SIGINT, signal.SIGTERM, 0.3),
                                              (signal.SIGHUP, signal.SIGINT, 0.1)])
def test_second_signal_during_shutdown_is_ignored(ros_domain, tmp_path, first, second, gap):
    p = _start(tmp_path, 'run')
    try:
        assert p.stdout.readline().strip() == 'ready'
        p.send_signal(first)
        time.sleep(gap)                        # inside on_exit's 1 s
        p.send_signal(second)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert (tmp_path / 'mark').read_text() == 'clean'      # on_exit ran to the end
    assert 'Traceback' not in err
    assert 'ignored' in err                                 # and said so


def test_configuration_error_is_one_line_exit_2(ros_domain, tmp_path):
    p = _start(tmp_path, 'config')
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2
    assert err.strip() == 'slow: configuration error: parameter rate=-1 out of range'


def test_node_exit_sets_the_code(ros_domain, tmp_path):
    p = _start(tmp_path, 'exit')
    out, err = p.communicate(timeout=30)
    assert p.returncode == 3 and err.strip() == 'slow: bag path exists'
