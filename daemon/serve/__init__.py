"""``nbv-capture serve``: the rig as a server of moves and captures (recordings/PROTOCOL.md).

* :mod:`daemon.serve.protocol`: parsing and checking of request lines, replies, errors;
* :mod:`daemon.serve.server`: the listener, one client at a time, the request handlers;
* :mod:`daemon.serve.cli`: the click command.
"""
