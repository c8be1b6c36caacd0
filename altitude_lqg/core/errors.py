"""Errors a user can cause; the command line turns each into one line and exit status 2."""


class UserError(Exception):
    """A bad input (file, parameter, bag) described in one line for the user."""
