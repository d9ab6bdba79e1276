"""The offline pipeline that builds the env's dynamics models: recordings into training windows
(dynamics_data), fitting and fine-tuning (dynamics_fit), distillation into the fast MLP (distill),
the ground-truth robot simulator that stands in for the robot (robot_sim), and import of the
authors' torch weights (torch_import). The env (envs.limo) imports none of it."""
