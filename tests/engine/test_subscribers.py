from engine.subscribers import Subscribers


def test_every_callback_added_gets_each_value_until_it_is_removed():
    subs = Subscribers()
    got_a, got_b = [], []
    remove_a = subs.add(got_a.append)
    subs.add(got_b.append)
    subs.notify(1)
    remove_a()
    remove_a()                                  # removing twice is harmless
    subs.notify(2)
    assert got_a == [1] and got_b == [1, 2]


def test_a_callback_may_remove_itself_while_being_notified():
    subs = Subscribers()
    got = []
    remove = None

    def once(v):
        got.append(v)
        remove()

    remove = subs.add(once)
    subs.notify("x")
    subs.notify("y")
    assert got == ["x"]


def test_a_snapshot_is_a_copy_the_owner_may_call_while_others_change_the_list():
    subs = Subscribers()
    got = []
    subs.add(got.append)
    snap = subs.snapshot()
    subs.add(lambda v: got.append(("late", v)))         # added after the snapshot: not in it
    for cb in snap:
        cb(1)
    assert got == [1] and len(subs.snapshot()) == 2
