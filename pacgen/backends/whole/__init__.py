"""The whole-problem stack, kept as the alternative to the structured one: the OCP (8) generated as
one CasADi NLP for the whole horizon. The nlp backend's ``solver = "sqpmethod"`` (sqpmethod: CasADi's
SQP with qrqp) and the rti backend's ``qp = "osqp"`` (osqp_rti: one sparse QP per step solved by
OSQP's generated ADMM, whose mutable state osqp_state moves into the caller's workspace). Code and
compile time grow with N; the sqpmethod library keeps solver memory per library (one thread).
"""
