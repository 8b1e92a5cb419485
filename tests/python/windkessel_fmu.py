"""A three-element Windkessel as a PythonFMU slave (FMI 2.0 co-simulation), written as a third
party would: its own names (input `inflow`, output `pressure`), SI units (m3/s, Pa, declared in
the scene since PythonFMU writes no units), and the integrator of tests/fmu_c/windkessel.c (the
exact solution of the RC part for an inflow held over each step).

    pythonfmu build -f tests/python/windkessel_fmu.py -d OUT     # OUT/Windkessel.fmu
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Windkessel(Fmi2Slave):
    author = "cusp tests"
    description = "RCR Windkessel in SI units (R_p = 8366980 Pa s/m3, C = 1.67055e-8 m3/Pa, R_d = 128764600 Pa s/m3)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.r_p = 8366980.0
        self.c = 1.67055e-8
        self.r_d = 128764600.0
        self.p_d = 0.0
        self.p_c = 12532.302592  # 94 mmHg
        self.inflow = 0.0
        self.pressure = self.p_c
        self.register_variable(Real("inflow", causality=Fmi2Causality.input))
        self.register_variable(Real("pressure", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        p_inf = self.p_d + self.r_d * self.inflow
        self.p_c = p_inf + (self.p_c - p_inf) * math.exp(-step_size / (self.r_d * self.c))
        self.pressure = self.p_c + self.r_p * self.inflow
        return True
