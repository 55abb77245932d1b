"""What eval, serving and the robot share: the policy file, planners, the executor, episodes.

Never imports training (``fodmp_cli.train``) or the stages (``fodmp_cli.stages``).
"""
