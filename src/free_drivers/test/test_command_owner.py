"""free_drivers.regulator.logic.CommandOwner: the regulator follows one command source."""
from free_drivers.regulator.logic import CommandOwner

CTL, INTRUDER = b'\x01' * 15 + b'\x03', b'\x01' * 15 + b'\x04'
P = 20000.0


def test_only_the_source_is_followed_per_message():
    o = CommandOwner('/free0/controller')
    o.update([('/free0/controller', CTL), ('/free0/intruder', INTRUDER)], matched=2)
    assert o.accept(P, gid=CTL)
    assert not o.accept(P, gid=INTRUDER) and o.refused['not_the_source'] == 1
    assert o.accept(0.0, gid=INTRUDER)            # a vent is followed from anyone
    assert o.accepted == 2 and o.refused_total == 1


def test_without_gids_a_foreign_publisher_on_the_graph_refuses_the_channel():
    o = CommandOwner('/free0/controller')
    assert o.update([('/free0/controller', CTL)], matched=1) == []
    assert o.accept(P)
    assert o.update([('/free0/controller', CTL), ('/free0/intruder', INTRUDER)], matched=2) == ['/free0/intruder']
    assert o.foreign == ['/free0/intruder']
    assert not o.accept(P) and not o.accept(1e9) and o.refused['foreign_publisher'] == 2
    assert o.accept(-5.0)                          # vent: followed
    assert o.update([('/free0/controller', CTL), ('/free0/intruder', INTRUDER)], matched=2) == []   # said once
    o.update([('/free0/controller', CTL)], matched=1)     # it left: the source is followed again
    assert o.foreign == [] and o.accept(P)


def test_a_matched_writer_the_graph_does_not_show_yet_is_unidentified():
    o = CommandOwner('/free0/controller')
    o.update([('/free0/controller', CTL)], matched=1)
    assert o.stale(2) and not o.stale(1)
    o.update([('/free0/controller', CTL)], matched=2)
    assert not o.accept(P) and o.refused['unidentified_publisher'] == 1


def test_guarded_bench_nodes_do_not_lock_the_source_out():
    """The player holds commands back itself; the console only ever vents."""
    o = CommandOwner('/free0/controller')
    o.update([('/free0/controller', CTL), ('/free_player', b'p' * 16), ('/console', b'c' * 16)], matched=3)
    assert o.foreign == [] and o.accept(P)


def test_no_source_follows_any_publisher():
    o = CommandOwner('')
    o.update([('/a', CTL), ('/b', INTRUDER)], matched=2)
    assert o.accept(P) and o.accept(P, gid=INTRUDER) and o.refused_total == 0
