"""Imported by the local pool's forkserver: load the engine and its compiled kernels once,
so that every forked worker starts with them."""

from trainer.hashtable.tasks import warm_up

warm_up()
