"""Steps per second of each exported FMU under fmpy (co-simulation at 1 ms, model exchange
with CVode at rtol 1e-6, output every 1 ms). Usage: fmu_bench.py DIR (from `cusp fmu --all`).
Prints `model version kind steps seconds` lines; tests/fmu_bench.rs runs it."""
import os, sys, time
import fmpy
from fmpy.util import read_csv

d = sys.argv[1]
for ver in ["fmi2", "fmi3"]:
    for m in ["rcr", "lv_table", "default_circulation", "windkessel4", "elastance_ventricle"]:
        fmu = os.path.join(d, ver, m + ".fmu")
        inp = read_csv(os.path.join(d, ver, m + "_in.csv"))
        n = len(inp) - 1
        stop = float(inp["time"][-1])
        for kind in ["CoSimulation", "ModelExchange"]:
            best = float("inf")
            for _ in range(3):
                t0 = time.perf_counter()
                fmpy.simulate_fmu(fmu, start_time=0.0, stop_time=stop, output_interval=1e-3, input=inp,
                                  fmi_type=kind, relative_tolerance=1e-6)
                best = min(best, time.perf_counter() - t0)
            print(m, ver, kind, n, f"{best:.6f}", flush=True)
        # The importer loop alone: an instance already loaded, setReal + doStep + getReal.
        md = fmpy.read_model_description(fmu)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        qs = [vr[c] for c in inp.dtype.names if c != "time"]
        ps = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        unz = fmpy.extract(fmu)
        cls = fmpy.fmi2.FMU2Slave if ver == "fmi2" else fmpy.fmi3.FMU3Slave
        s = cls(guid=md.guid, unzipDirectory=unz, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="b")
        s.instantiate()
        if ver == "fmi2":
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            put, get = s.setReal, s.getReal
        else:
            s.enterInitializationMode(startTime=0.0)
            put, get = s.setFloat64, s.getFloat64
        s.exitInitializationMode()
        q = [[float(inp[c][k]) for c in inp.dtype.names if c != "time"] for k in range(n)]
        t0 = time.perf_counter()
        for k in range(n):
            put(qs, q[k])
            s.doStep(k * 1e-3, 1e-3)
            get(ps)
        print(m, ver, "Loop", n, f"{time.perf_counter() - t0:.6f}", flush=True)
        s.terminate()
        s.freeInstance()
