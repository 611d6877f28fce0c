import io
import logging

from assay.progress import SimulationProgress, simulation_progress


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_log_lines_say_done_rate_and_time_left(caplog):
    clock = Clock()
    report = SimulationProgress("certify", stream=None, interval=10.0, clock=clock)
    with caplog.at_level(logging.INFO, logger="assay.progress"):
        clock.now = 1.0
        report(0, 4000)  # the start: no line, the rate counts from here
        clock.now = 3.0
        report(1000, 4000)
        clock.now = 4.0
        report(1500, 4000)  # within the interval: no line
        clock.now = 9.0
        report(4000, 4000)  # the end always gets a line
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        "certify: 1,000 of 4,000 simulations, 500 per second, 6 s left",
        "certify: 4,000 of 4,000 simulations, 500 per second, 0 s left",
    ]


def test_a_terminal_gets_a_bar():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream = Terminal()
    report = SimulationProgress("sample", stream=stream)
    report(10, 20)
    report(20, 20)
    assert "sample: 100%" in stream.getvalue() and "20.0/20.0" in stream.getvalue()


def test_quiet_means_no_callback():
    assert simulation_progress(quiet=True) is None
    assert callable(simulation_progress(quiet=False))


def test_the_rate_leaves_out_simulations_resumed_before_the_first_report(caplog):
    clock = Clock()
    report = SimulationProgress("certify", stream=None, clock=clock)
    with caplog.at_level(logging.INFO, logger="assay.progress"):
        report(3000, 4000)  # 3,000 read from a store
        clock.now = 2.0
        report(4000, 4000)
    assert [r.getMessage() for r in caplog.records] == [
        "certify: 4,000 of 4,000 simulations, 500 per second, 0 s left"
    ]
