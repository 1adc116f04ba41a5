"""SequenceGapCounter and the loss warning text (hacoll_ros.ros.loss)."""

from hacoll_ros.ros.loss import before_first_warning, loss_warning, SequenceGapCounter


def test_gaps_are_counted_with_one_publisher():
    c = SequenceGapCounter()
    assert [c.update(s, 1) for s in (1, 2, 5, 6, 10)] == [0, 0, 2, 0, 3]
    assert c.lost == 5 and c.untracked == 0
    assert c.update(1, 1) == 0          # restarted publisher: no loss, tracking restarts
    assert c.update(3, 1) == 1
    assert c.update(3, 1) == 0          # repeated number: no loss either
    assert c.stats() == {'lost': 6, 'lost_before_first': 0, 'loss_untracked': 0}


def test_untracked_messages_count_nothing_lost():
    c = SequenceGapCounter()
    assert c.update(4, 1) == 0
    assert c.update(9, 2) == 0          # two publishers: nothing counted ...
    assert c.update(4, 2) == 0
    assert c.update(None, 1) == 0       # ... nor without a sequence number
    assert c.update(30, 0) == 0         # nor when no publisher is known
    assert c.update(20, 1) == 0         # first tracked message after untracked ones
    assert c.update(22, 1) == 1
    assert (c.lost, c.untracked) == (1, 4)
    assert c.lost_before_first == 3     # only the very first message: 1..3 never arrived


def test_update_from_message_info():
    c = SequenceGapCounter()
    assert c.update_from_info({'publication_sequence_number': 7, 'source_timestamp': 1}, 1) \
        == (0, 7)
    assert c.update_from_info({'publication_sequence_number': 11}, 1) == (3, 11)
    assert c.update_from_info({}, 1) == (0, None)
    assert c.update_from_info(None, 1) == (0, None)
    assert c.stats() == {'lost': 3, 'lost_before_first': 6, 'loss_untracked': 2}


def test_loss_warning_names_gap_topic_and_total():
    text = loss_warning(3, 11, '/human/skeleton', 17)
    assert '3 message(s) lost before publication #11 on /human/skeleton (17 in total)' in text
    assert 'queue_depth' in text


def test_messages_before_the_first_received_are_counted_separately():
    c = SequenceGapCounter()
    assert c.update(6, 1) == 0          # publisher numbers from 1: #1..#5 never arrived
    assert (c.lost, c.lost_before_first, c.last_before_first) == (0, 5, 5)
    assert c.update(8, 1) == 1          # an ordinary gap goes to lost
    assert c.last_before_first == 0
    assert c.update(8, 1) == 0          # a repeated number counts nothing
    assert c.update(3, 1) == 0          # restarted publisher: its #1, #2 never arrived
    assert (c.lost, c.lost_before_first, c.last_before_first) == (1, 7, 2)
    assert c.update(1, 1) == 0          # restarted again, first message received: nothing
    assert c.lost_before_first == 7
    assert c.update(4, 2) == 0          # untracked phase ...
    assert c.update(9, 1) == 0          # ... then tracking resumes without counting 1..8
    assert (c.lost, c.lost_before_first, c.untracked) == (1, 7, 1)


def test_first_message_untracked_counts_nothing_before_it():
    c = SequenceGapCounter()
    assert c.update(40, 2) == 0
    assert c.update(41, 1) == 0
    assert c.stats() == {'lost': 0, 'lost_before_first': 0, 'loss_untracked': 1}


def test_before_first_warning_names_count_topic_and_total():
    text = before_first_warning(5, 6, '/human/skeleton', 9)
    assert 'publication #6' in text and '5 earlier message(s)' in text
    assert '/human/skeleton' in text and '9 in total' in text
