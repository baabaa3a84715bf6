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


class WantsOnce:
    """An observer that wants the state at one strain [-] and then none (no ``resume``
    method: a resumed run must refuse it where that strain is past)."""

    def __init__(self, at):
        self.at = at

    def next_strain(self):
        return self.at

    def update(self, state):
        self.at = float("inf")

    def close(self):
        pass
