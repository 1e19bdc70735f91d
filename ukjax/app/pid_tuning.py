"""``python -m ukjax.app.pid_tuning``: rerun the search that chose the PID defaults (ukjax.pid_tuning)
and print each stage and the result."""
import jax

from ..pid_tuning import choose_pid_gains

if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    print(choose_pid_gains(log=print))
