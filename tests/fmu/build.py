"""Builds the test FMUs from `simple_ecs.c` at test time: the system C compiler, the FMI
headers that fmpy ships, a modelDescription.xml written here for an engine's cylinders,
injectors and fuel pumps. FMI 2.0 or 3.0; variants that crash, return Error, may be
instantiated only once per process, have no co-simulation interface or no binary, or
name their variables otherwise (`names`: interface name -> FMU variable name, and
`extra_inputs`, FMU inputs the ECS does not use; a name ending in ":bool" is a Boolean)."""
from __future__ import annotations

import os
import shutil
import subprocess
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

HERE = Path(__file__).parent
INPUTS = ("speed_a", "rail_p_a", "rcs_speed_setpoint_rpm")
PARAMS = (("kp_speed", 4.0), ("ki_speed", 1.0), ("kp_rail", 0.3), ("ki_rail", 1.5), ("rail_set_bar", 900.0),
          ("rated_rpm", 97.0), ("dur0_s", 0.5e-3), ("dur_per_fuel_s", 33.0e-3), ("crash_above_rpm", -1.0),
          ("error_above_rpm", -1.0))


def headers() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


def outputs(spec) -> list[str]:
    c, i, p = spec.n_cyl, spec.injectors.per_cylinder, spec.fuel_pumps.count
    return [f"inj_dur_{a + 1}_{b + 1}" for a in range(c) for b in range(i)] + [f"fcv_pct_{k + 1}" for k in range(p)]


def _variables(version, spec, params, names=None, extra_inputs=()):
    names = names or {}
    rows = []   # (name, vr, causality, variability, start); a start of False: a Boolean
    rows += [(names.get(n, n), k, "input", "continuous", 0.0) for k, n in enumerate(INPUTS)]
    rows += [(n.removesuffix(":bool"), 50 + k, "input", "discrete" if n.endswith(":bool") else "continuous",
              False if n.endswith(":bool") else 0.0) for k, n in enumerate(extra_inputs)]
    rows += [(n, 10 + k, "parameter", "fixed", params.get(n, v)) for k, (n, v) in enumerate(PARAMS)]
    rows += [(names.get(n, n), 100 + k, "output", "discrete", None) for k, n in enumerate(outputs(spec))]
    return rows


def model_description(version, spec, name, token, *, once=False, cosim=True, params=None, names=None,
                      extra_inputs=()) -> str:
    rows = _variables(version, spec, params or {}, names, extra_inputs)
    flag = "true" if once else "false"
    if version == 2:
        kind = (f'<CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true" '
                f'canBeInstantiatedOnlyOncePerProcess="{flag}"/>' if cosim else
                f'<ModelExchange modelIdentifier="{name}" canBeInstantiatedOnlyOncePerProcess="{flag}"/>')
        var = []
        for n, vr, caus, varb, start in rows:
            init = ' initial="exact"' if caus == "parameter" else ""
            st = f' start="{start!r}"' if start is not None else ""
            typ, st = ("Boolean", ' start="false"') if start is False else ("Real", st)
            var.append(f'    <ScalarVariable name={quoteattr(n)} valueReference="{vr}" causality="{caus}" '
                       f'variability="{varb}"{init}><{typ}{st}/></ScalarVariable>')
        outs = [i + 1 for i, r in enumerate(rows) if r[2] == "output"]
        structure = "<ModelStructure><Outputs>" + "".join(f'<Unknown index="{i}"/>' for i in outs) + \
                    "</Outputs></ModelStructure>"
        head = f'<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{token}" ' \
               f'variableNamingConvention="flat" numberOfEventIndicators="0">'
    else:
        kind = (f'<CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true" '
                f'canBeInstantiatedOnlyOncePerProcess="{flag}"/>' if cosim else
                f'<ModelExchange modelIdentifier="{name}" canBeInstantiatedOnlyOncePerProcess="{flag}"/>')
        var = ['    <Float64 name="time" valueReference="999" causality="independent" variability="continuous"/>']
        for n, vr, caus, varb, start in rows:
            st = f' start="{start!r}"' if start is not None else ""
            typ, st = ("Boolean", ' start="false"') if start is False else ("Float64", st)
            var.append(f'    <{typ} name={quoteattr(n)} valueReference="{vr}" causality="{caus}" '
                       f'variability="{varb}"{st}/>')
        structure = "<ModelStructure>" + "".join(f'<Output valueReference="{vr}"/>' for _, vr, c, _, _ in rows
                                                 if c == "output") + "</ModelStructure>"
        head = f'<fmiModelDescription fmiVersion="3.0" modelName="{name}" instantiationToken="{token}">'
    return "\n".join(['<?xml version="1.0" encoding="UTF-8"?>', head, f"  {kind}", "  <ModelVariables>", *var,
                      "  </ModelVariables>", f"  {structure}", "</fmiModelDescription>", ""])


def build(out_dir, spec, *, version=2, name="simple_ecs", once=False, cosim=True, binary=True, params=None,
          names=None, extra_inputs=()) -> Path:
    """out_dir/<name>.fmu for `spec` (an EngineSpec); `params`: start values of the
    parameters (PARAMS)."""
    out_dir = Path(out_dir)
    work = out_dir / f"{name}-build"
    shutil.rmtree(work, ignore_errors=True)
    (work / "sources").mkdir(parents=True)
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"enginesim-test-{name}-{version}")) + "}"
    (work / "modelDescription.xml").write_text(model_description(version, spec, name, token, once=once,
                                                                 cosim=cosim, params=params, names=names,
                                                                 extra_inputs=extra_inputs))
    plat = "linux64" if version == 2 else "x86_64-linux"
    if binary:
        (work / "binaries" / plat).mkdir(parents=True)
        flags = [f"-DN_CYL={spec.n_cyl}", f"-DN_INJ={spec.injectors.per_cylinder}",
                 f"-DN_PUMP={spec.fuel_pumps.count}", *(["-DFMI3"] if version == 3 else []),
                 *(f"-D{k.upper()}={v!r}" for k, v in (params or {}).items()
                   if k in ("crash_above_rpm", "error_above_rpm"))]
        cc = os.environ.get("CC", "cc")
        subprocess.run([cc, "-shared", "-fPIC", "-O2", f"-I{headers()}", *flags, str(HERE / "simple_ecs.c"),
                        str(HERE / f"stubs{version}.c"), "-o", str(work / "binaries" / plat / f"{name}.so"), "-lm"],
                       check=True, capture_output=True, text=True)
    shutil.copy(HERE / "simple_ecs.c", work / "sources")
    fmu = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(work.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(work).as_posix())
    return fmu
