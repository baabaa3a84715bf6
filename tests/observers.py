"""Observers the run tests drive a simulation with."""


class Interrupt:
    """An observer that stops the run at a chosen strain [-], as Ctrl-C would."""

    def __init__(self, at):
        self.at = at

    def next_strain(self):
        return self.at

    def update(self, state):
        raise KeyboardInterrupt

    def close(self):
        pass
