"""FMU checks with importers nobody here wrote: fmpy (validation, simulation, FMU state) and
fmuloader (a second, independent ctypes importer).

Usage: fmu_fmpy.py COARSE_DIR FINE_DIR
  COARSE_DIR: `cusp fmu --all -o COARSE_DIR`            (fmi2/, fmi3/; reference at 1 ms)
  FINE_DIR:   `cusp fmu --all -o FINE_DIR --substeps 100 --me-reference --constant-flow 90`
              (constant input; reference with 100 native steps per 1 ms, outputs reported
              the model-exchange way)

Each check prints one line; the script exits 1 if any check fails. Run by tests/fmu_fmpy.rs.
"""
import ctypes
import math
import os
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, FMU2Model, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi3 import FMU3Slave
from fmpy.util import read_csv
from fmpy.validation import validate_fmu

# Every exported model is checked (discovered in COARSE_DIR/fmi2); these must be among them.
REQUIRED = ["rcr", "lv_table", "default_circulation", "windkessel4", "elastance_ventricle"]
MODELS = []
FAILED = []


def check(name, ok, detail=""):
    print(("ok   " if ok else "FAIL ") + name + (": " + detail if detail else ""))
    if not ok:
        FAILED.append(name)


def outputs(ref):
    return [c for c in ref.dtype.names if c != "time"]


def md_info(fmu):
    """(token, {name: vr}) from the FMU's modelDescription.xml."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    token = root.get("guid") or root.get("instantiationToken")
    vrs = {}
    for v in root.iter():
        if v.get("valueReference") is not None and v.get("name") is not None:
            vrs[v.get("name")] = int(v.get("valueReference"))
    return token, vrs


def run_cs(coarse):
    """Validation; co-simulation at the native step reproduces the native result bitwise."""
    for ver in ["fmi2", "fmi3"]:
        for m in MODELS:
            fmu = os.path.join(coarse, ver, m + ".fmu")
            problems = validate_fmu(fmu)
            check(f"{ver} {m}: validate_fmu", problems == [], "; ".join(problems))
            inp = read_csv(os.path.join(coarse, ver, m + "_in.csv"))
            ref = read_csv(os.path.join(coarse, ver, m + "_ref.csv"))
            step = float(ref["time"][1] - ref["time"][0])
            r = fmpy.simulate_fmu(fmu, start_time=0.0, stop_time=float(ref["time"][-1]), output_interval=step,
                                  input=inp, fmi_type="CoSimulation")
            same_len = len(r) == len(ref)
            # Bitwise: the FMU runs the same Circulation::advance calls with the same inputs.
            bad = [c for c in outputs(ref) if not (same_len and np.array_equal(r[c], ref[c]))]
            check(f"{ver} {m}: co-simulation == native, bitwise ({len(ref)} rows)", not bad,
                  f"differs in {bad}" + ("" if same_len else f" ({len(r)} vs {len(ref)} rows)"))


def run_me(fine):
    """Model exchange with CVode against the native model, to CVode's tolerance.

    Input: a constant 90 ml/s at every port (fmpy's CVode runs past each output point with
    the old input, so a time-varying input makes the importer, not the FMU, decide when it
    changes). Reference: the native model with 100 BDF2 substeps per 1 ms, outputs evaluated
    the model-exchange way (pressure at t with the input at t); its own error is ~1e-9 of
    max|P|. The CVode result must agree to 1e-6 of max|P| at rtol 1e-8 and improve at least
    10x from rtol 1e-6 to 1e-8 (measured: ~2e-6 -> ~4e-8), i.e. the FMU's ODE is the native
    one and the remaining difference is the integrator's."""
    for ver in ["fmi2", "fmi3"]:
        for m in MODELS:
            fmu = os.path.join(fine, ver, m + ".fmu")
            inp = read_csv(os.path.join(fine, ver, m + "_in.csv"))
            ref = read_csv(os.path.join(fine, ver, m + "_ref.csv"))
            step = float(ref["time"][1] - ref["time"][0])
            err = {}
            for rtol in (1e-6, 1e-8):
                r = fmpy.simulate_fmu(fmu, start_time=0.0, stop_time=float(ref["time"][-1]), output_interval=step,
                                      input=inp, fmi_type="ModelExchange", solver="CVode", relative_tolerance=rtol)
                if len(r) != len(ref):
                    err[rtol] = None
                    continue
                err[rtol] = max(float(np.abs(r[c] - ref[c]).max()) / float(np.abs(ref[c]).max()) for c in outputs(ref))
            if None in err.values():
                check(f"{ver} {m}: model exchange rows", False, f"{len(ref)} reference rows")
                continue
            e6, e8 = err[1e-6], err[1e-8]
            ok = e8 <= 1e-6 and (e6 < 1e-12 or e8 <= e6 / 10)
            check(f"{ver} {m}: model exchange (CVode) vs native", ok, f"max rel. diff {e6:.2e} at rtol 1e-6, {e8:.2e} at rtol 1e-8")


def make_callbacks(messages):
    def logger(env, name, status, category, message):
        messages.append((status, (message or b"").decode("utf-8", "replace")))
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(lambda n, s: None)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(lambda p: None)
    return cb


def unzip(fmu):
    d = tempfile.mkdtemp(prefix="cusp_fmu_")
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d)
    return d


def fmi2_slave(fmu, messages):
    md = fmpy.read_model_description(fmu)
    d = unzip(fmu)
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="t")
    cb = make_callbacks(messages)
    s.instantiate(callbacks=cb)
    s._keep_cb = cb
    return s, md, d


def run_state(coarse):
    """fmpy's FMU state get/serialise/deserialise/set continues bitwise identically."""
    for ver in ["fmi2", "fmi3"]:
        m = "default_circulation"
        fmu = os.path.join(coarse, ver, m + ".fmu")
        inp = read_csv(os.path.join(coarse, ver, m + "_in.csv"))
        ref = read_csv(os.path.join(coarse, ver, m + "_ref.csv"))
        md = fmpy.read_model_description(fmu)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        qs = [vr[c] for c in inp.dtype.names if c != "time"]
        ps = [vr[c] for c in outputs(ref)]
        d = unzip(fmu)
        if ver == "fmi2":
            s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="s")
            s.instantiate()
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            s.exitInitializationMode()
            get, put = s.getReal, s.setReal
            get_state, set_state = s.getFMUstate, s.setFMUstate
            ser, deser = s.serializeFMUstate, s.deSerializeFMUstate
        else:
            s = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="s")
            s.instantiate()
            s.enterInitializationMode(startTime=0.0)
            s.exitInitializationMode()
            get, put = s.getFloat64, s.setFloat64
            get_state, set_state = s.getFMUState, s.setFMUState
            ser, deser = s.serializeFMUState, s.deserializeFMUState
        h = float(ref["time"][1] - ref["time"][0])
        k_save, k_end = 800, 1000

        def steps(k0, k1):
            rows = []
            for k in range(k0, k1):
                t = float(inp["time"][k])
                put(qs, [float(inp[c][k]) for c in inp.dtype.names if c != "time"])
                s.doStep(t, h)
                rows.append(get(ps))
            return np.array(rows)

        steps(0, k_save)
        blob = ser(get_state())
        a = steps(k_save, k_end)
        set_state(deser(blob))
        b = steps(k_save, k_end)
        want = np.column_stack([ref[c][k_save + 1:k_end + 1] for c in outputs(ref)])
        check(f"{ver} {m}: FMU state round trip continues bitwise ({len(blob)} bytes, steps {k_save}..{k_end})",
              np.array_equal(a, b) and np.array_equal(a, want))
        s.terminate()
        s.freeInstance()
        shutil.rmtree(d, ignore_errors=True)


def run_simulate_continuation(coarse):
    """fmpy.simulate_fmu's own continuation: stop at 0.8 s without terminating, serialise the
    FMU state, then continue to 1.6 s twice from that state (fmu_state=bytes). The two
    continuations must be bitwise identical. Against the uninterrupted native run they agree
    to round-off only: restarted, fmpy's time grid is 0.8 + n*h instead of k*h, which differs
    in the last bit at some points, so the linearly interpolated input does too (measured
    3.5e-17 of max|P|; we allow 1e-14)."""
    for ver in ["fmi2", "fmi3"]:
        m = "elastance_ventricle"
        fmu = os.path.join(coarse, ver, m + ".fmu")
        inp = read_csv(os.path.join(coarse, ver, m + "_in.csv"))
        ref = read_csv(os.path.join(coarse, ver, m + "_ref.csv"))
        md = fmpy.read_model_description(fmu)
        d = unzip(fmu)
        inst = fmpy.instantiate_fmu(d, md, "CoSimulation")
        h = float(ref["time"][1] - ref["time"][0])
        fmpy.simulate_fmu(d, start_time=0.0, stop_time=0.8, output_interval=h, input=inp,
                          fmu_instance=inst, terminate=False)
        state = inst.getFMUState()
        blob = inst.serializeFMUState(state)
        inst.freeFMUState(state)
        runs = [fmpy.simulate_fmu(d, start_time=0.8, stop_time=1.6, output_interval=h, input=inp,
                                  fmu_instance=inst, fmu_state=blob, terminate=False) for _ in range(2)]
        k0 = int(round(0.8 / h))
        same = len(runs[0]) == len(runs[1]) and all(np.array_equal(runs[0][c], runs[1][c]) for c in outputs(ref))
        if len(runs[0]) == len(ref) - k0:
            err = max(float(np.abs(runs[0][c] - ref[c][k0:]).max() / np.abs(ref[c]).max()) for c in outputs(ref))
        else:
            err = float("inf")
        check(f"{ver} {m}: simulate_fmu continuations from one serialised state are bitwise identical", same)
        check(f"{ver} {m}: simulate_fmu continuation == uninterrupted native run to round-off", err <= 1e-14, f"max rel. diff {err:.1e}")
        inst.terminate()
        inst.freeInstance()
        shutil.rmtree(d, ignore_errors=True)


def expect_error(name, messages, fn, needle):
    messages.clear()
    try:
        fn()
        check(name, False, "no error status")
        return
    except FMICallException as e:
        status = e.status
    except Exception as e:  # instantiate failing is reported as a plain Exception by fmpy
        status = str(e)
    text = " | ".join(m for _, m in messages)
    check(name, needle in text and any(st == 3 for st, _ in messages), f"status {status}; logged: {text[:200]}")


def run_misuse(coarse):
    """Misuse returns an error status with a logged message, never a crash."""
    fmu = os.path.join(coarse, "fmi2", "rcr.fmu")
    msgs = []
    s, md, d = fmi2_slave(fmu, msgs)
    expect_error("fmi2 doStep before initialisation", msgs, lambda: s.doStep(0.0, 1e-3), "not allowed in state Instantiated")
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    expect_error("fmi2 doStep with a negative step", msgs, lambda: s.doStep(0.0, -1e-3), "must be positive")
    expect_error("fmi2 doStep with a zero step", msgs, lambda: s.doStep(0.0, 0.0), "must be positive")
    q = [v.valueReference for v in md.modelVariables if v.name == "Q_aorta"]
    expect_error("fmi2 NaN input flow", msgs, lambda: s.setReal(q, [float("nan")]), "not finite")
    expect_error("fmi2 doStep at the wrong time", msgs, lambda: s.doStep(0.5, 1e-3), "is not the FMU's time")
    p = [v.valueReference for v in md.modelVariables if v.name == "windkessel.r_p"]
    expect_error("fmi2 parameter change after initialisation", msgs, lambda: s.setReal(p, [1.0]), "parameters are fixed")
    expect_error("fmi2 unknown value reference", msgs, lambda: s.getReal([999]), "unknown value reference 999")
    # The instance still works after every rejected call.
    s.setReal(q, [100.0])
    s.doStep(0.0, 1e-3)
    check("fmi2 instance usable after rejected calls", math.isfinite(s.getReal([2])[0]))
    s.terminate()
    s.freeInstance()
    shutil.rmtree(d, ignore_errors=True)

    # Missing resource: instantiate returns NULL and logs why.
    d = unzip(fmu)
    os.remove(os.path.join(d, "resources", "model.toml"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier="rcr", instanceName="t")
    cb = make_callbacks(msgs)
    expect_error("fmi2 missing resource", msgs, lambda: s.instantiate(callbacks=cb), "cannot read the model file")
    shutil.rmtree(d, ignore_errors=True)

    # Wrong GUID.
    d = unzip(fmu)
    s = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=d, modelIdentifier="rcr", instanceName="t")
    expect_error("fmi2 GUID mismatch", msgs, lambda: s.instantiate(callbacks=cb), "does not match")
    shutil.rmtree(d, ignore_errors=True)

    # FMI 3.
    fmu3 = os.path.join(coarse, "fmi3", "rcr.fmu")
    md3 = fmpy.read_model_description(fmu3)
    d = unzip(fmu3)
    msgs3 = []

    def log3(env, status, category, message):
        msgs3.append((status, (message or b"").decode("utf-8", "replace")))

    s = FMU3Slave(guid=md3.guid, unzipDirectory=d, modelIdentifier="rcr", instanceName="t")
    s.instantiate(logMessage=log3)
    expect_error("fmi3 doStep before initialisation", msgs3, lambda: s.doStep(0.0, 1e-3), "not allowed in state Instantiated")
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    expect_error("fmi3 doStep with a zero step", msgs3, lambda: s.doStep(0.0, 0.0), "must be positive")
    q3 = [v.valueReference for v in md3.modelVariables if v.name == "Q_aorta"]
    expect_error("fmi3 NaN input flow", msgs3, lambda: s.setFloat64(q3, [float("nan")]), "not finite")
    s.terminate()
    s.freeInstance()
    os.remove(os.path.join(d, "resources", "model.toml"))
    s = FMU3Slave(guid=md3.guid, unzipDirectory=d, modelIdentifier="rcr", instanceName="t")
    expect_error("fmi3 missing resource", msgs3, lambda: s.instantiate(logMessage=log3), "cannot read the model file")
    shutil.rmtree(d, ignore_errors=True)


def run_fmuloader(coarse):
    """A second importer (fmuloader, pure ctypes, not ours) reproduces the native result."""
    try:
        from fmuloader.fmi2 import Fmi2Slave, Fmi2Type
        from fmuloader.fmi3 import Fmi3Slave
    except ImportError:
        check("fmuloader importable (pip install fmuloader==0.1.2rc0)", False)
        return
    for ver in ["fmi2", "fmi3"]:
        m = "default_circulation"
        fmu = os.path.join(coarse, ver, m + ".fmu")
        token, vr = md_info(fmu)
        inp = read_csv(os.path.join(coarse, ver, m + "_in.csv"))
        ref = read_csv(os.path.join(coarse, ver, m + "_ref.csv"))
        qs = [vr[c] for c in inp.dtype.names if c != "time"]
        ps = [vr[c] for c in outputs(ref)]
        if ver == "fmi2":
            s = Fmi2Slave(fmu, model_identifier=m)
            s.instantiate("fl", Fmi2Type.CO_SIMULATION, guid=token)
            s.setup_experiment(start_time=0.0)
            s.enter_initialization_mode()
            s.exit_initialization_mode()
            get, put = s.get_real, s.set_real
        else:
            s = Fmi3Slave(fmu, model_identifier=m)
            s.instantiate_co_simulation("fl", instantiation_token=token)
            s.enter_initialization_mode(start_time=0.0)
            s.exit_initialization_mode()
            get, put = s.get_float64, s.set_float64
        rows = [get(ps)]
        h = float(ref["time"][1] - ref["time"][0])
        for k in range(len(ref) - 1):
            put(qs, [float(inp[c][k]) for c in inp.dtype.names if c != "time"])
            s.do_step(float(inp["time"][k]), h)
            rows.append(get(ps))
        s.terminate()
        s.free_instance()
        want = np.column_stack([ref[c] for c in outputs(ref)])
        check(f"{ver} {m}: fmuloader co-simulation == native, bitwise", np.array_equal(np.array(rows), want))


if __name__ == "__main__":
    coarse, fine = sys.argv[1], sys.argv[2]
    MODELS.extend(sorted(f[:-4] for f in os.listdir(os.path.join(coarse, "fmi2")) if f.endswith(".fmu")))
    check(f"shipped models exported: {', '.join(MODELS)}", all(m in MODELS for m in REQUIRED))
    run_cs(coarse)
    run_me(fine)
    run_state(coarse)
    run_simulate_continuation(coarse)
    run_misuse(coarse)
    run_fmuloader(coarse)
    print(f"{len(FAILED)} failed" if FAILED else "all passed")
    sys.exit(1 if FAILED else 0)
