"""The lab: everything that does not fly. Evaluation, benchmarks, training, the closed-loop demo
and its report, sim export, and the synthetic camera driver (it renders the simulator, so it lives
here and reaches the service only by its entry-point name, like any third-party driver)."""
