/*
 * The FMI 2.0 co-simulation boilerplate of ecogear's FMU wrappers: the instance, its
 * life cycle and the variable access, every function of fmi2Functions.h but fmi2DoStep,
 * which the generated PREFIX_fmu.c defines (it calls the routine). Included once, by that
 * file, after it defines:
 *   ECOGEAR_FMU_GUID       the model description's GUID (a string)
 *   ECOGEAR_FMU_N_REAL     the number of Real variables (value references 1..N_REAL)
 *   VR_CURRENT_GEAR, VR_NEXT_GEAR, VR_STATUS   the Integer variables' value references
 * and optionally:
 *   ECOGEAR_FMU_N_REAL_IN  how many of the Reals are inputs (the first ones; the rest are
 *                          outputs fmi2DoStep writes): default all of them
 *   ECOGEAR_FMU_REAL_START the Reals' start values, an initializer list (default all 0)
 * The instance is the only heap use, through the importer's allocateMemory.
 */
#ifndef ECOGEAR_FMI2_COMMON_H
#define ECOGEAR_FMI2_COMMON_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef ECOGEAR_FMU_N_REAL_IN
#define ECOGEAR_FMU_N_REAL_IN ECOGEAR_FMU_N_REAL
#endif

typedef struct {
    fmi2CallbackFunctions cb;
    char *name; /* a copy: the importer's instanceName need not outlive fmi2Instantiate */
    fmi2Real real[ECOGEAR_FMU_N_REAL]; /* the Real variables, by value reference - 1 */
    fmi2Integer current_gear, next_gear, status;
    fmi2Real time;
    /* the DP's minimum dwell: how long current_gear has been engaged, counted from the gears
     * the importer reports at each doStep (free to shift at the first; unused elsewhere) */
    int32_t held, last_gear, started;
} instance;

static void log_error(const instance *m, fmi2Status s, const char *msg)
{
    if (m != NULL && m->cb.logger != NULL) {
        m->cb.logger(m->cb.componentEnvironment, m->name, s, "logError", "%s", msg);
    }
}

/* The Reals' start values (modelDescription.xml's start attributes). */
static void start_values(instance *m)
{
#ifdef ECOGEAR_FMU_REAL_START
    static const fmi2Real start[ECOGEAR_FMU_N_REAL] = ECOGEAR_FMU_REAL_START;
    memcpy(m->real, start, sizeof m->real);
#else
    memset(m->real, 0, sizeof m->real);
#endif
}

const char *fmi2GetTypesPlatform(void)
{
    return fmi2TypesPlatform;
}

const char *fmi2GetVersion(void)
{
    return fmi2Version;
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)c;
    (void)loggingOn;
    (void)nCategories;
    (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    instance *m;
    (void)fmuResourceLocation;
    (void)visible;
    (void)loggingOn;
    if (functions == NULL || functions->allocateMemory == NULL ||
        functions->freeMemory == NULL) {
        return NULL;
    }
    if (fmuType != fmi2CoSimulation || fmuGUID == NULL ||
        strcmp(fmuGUID, ECOGEAR_FMU_GUID) != 0) {
        if (functions->logger != NULL) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                              "logError", "not this FMU's GUID, or not co-simulation");
        }
        return NULL;
    }
    m = (instance *)functions->allocateMemory(1u, sizeof(instance));
    if (m == NULL) {
        return NULL;
    }
    memset(m, 0, sizeof *m);
    start_values(m);
    m->cb = *functions;
    if (instanceName != NULL) {
        const size_t len = strlen(instanceName);
        m->name = (char *)functions->allocateMemory(len + 1u, 1u);
        if (m->name == NULL) {
            functions->freeMemory(m);
            return NULL;
        }
        memcpy(m->name, instanceName, len + 1u);
    }
    m->current_gear = 1;
    m->next_gear = 1;
    m->status = 0;
    return m;
}

void fmi2FreeInstance(fmi2Component c)
{
    instance *m = (instance *)c;
    if (m != NULL) {
        if (m->name != NULL) {
            m->cb.freeMemory(m->name);
        }
        m->cb.freeMemory(m);
    }
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    instance *m = (instance *)c;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (m == NULL) {
        return fmi2Error;
    }
    m->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    return c != NULL ? fmi2OK : fmi2Error;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return c != NULL ? fmi2OK : fmi2Error;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    return c != NULL ? fmi2OK : fmi2Error;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    instance *m = (instance *)c;
    if (m == NULL) {
        return fmi2Error;
    }
    start_values(m);
    m->current_gear = 1;
    m->next_gear = 1;
    m->status = 0;
    m->time = 0.0;
    m->started = 0;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    const instance *m = (const instance *)c;
    size_t i;
    if (m == NULL || (nvr > 0u && (vr == NULL || value == NULL))) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] < 1u || vr[i] > (fmi2ValueReference)ECOGEAR_FMU_N_REAL) {
            log_error(m, fmi2Error, "fmi2GetReal: unknown value reference");
            return fmi2Error;
        }
        value[i] = m->real[vr[i] - 1u];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    instance *m = (instance *)c;
    size_t i;
    if (m == NULL || (nvr > 0u && (vr == NULL || value == NULL))) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] < 1u || vr[i] > (fmi2ValueReference)ECOGEAR_FMU_N_REAL) {
            log_error(m, fmi2Error, "fmi2SetReal: unknown value reference");
            return fmi2Error;
        }
        if (vr[i] > (fmi2ValueReference)ECOGEAR_FMU_N_REAL_IN) {
            log_error(m, fmi2Error, "fmi2SetReal: an output cannot be set");
            return fmi2Error;
        }
        m->real[vr[i] - 1u] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    const instance *m = (const instance *)c;
    size_t i;
    if (m == NULL || (nvr > 0u && (vr == NULL || value == NULL))) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] == VR_CURRENT_GEAR) {
            value[i] = m->current_gear;
        } else if (vr[i] == VR_NEXT_GEAR) {
            value[i] = m->next_gear;
        } else if (vr[i] == VR_STATUS) {
            value[i] = m->status;
        } else {
            log_error(m, fmi2Error, "fmi2GetInteger: unknown value reference");
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    instance *m = (instance *)c;
    size_t i;
    if (m == NULL || (nvr > 0u && (vr == NULL || value == NULL))) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] != VR_CURRENT_GEAR) {
            log_error(m, fmi2Error, "fmi2SetInteger: only current_gear is an input");
            return fmi2Error;
        }
        m->current_gear = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    (void)vr;
    (void)value;
    return (c != NULL && nvr == 0u) ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    (void)vr;
    (void)value;
    return (c != NULL && nvr == 0u) ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    (void)vr;
    (void)value;
    return (c != NULL && nvr == 0u) ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    (void)vr;
    (void)value;
    return (c != NULL && nvr == 0u) ? fmi2OK : fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    (void)c;
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)c;
    (void)s;
    (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    (void)c;
    (void)s;
    (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)c;
    (void)s;
    (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    (void)c;
    (void)s;
    (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)c;
    (void)s;
    (void)value;
    return fmi2Discard;
}

/* Not supported (canGetAndSetFMUstate, canSerializeFMUstate and
 * providesDirectionalDerivative are false in modelDescription.xml). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    (void)c;
    (void)s;
    return fmi2Error;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    (void)c;
    (void)s;
    return fmi2Error;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    (void)c;
    (void)s;
    return fmi2Error;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
{
    (void)c;
    (void)s;
    (void)n;
    return fmi2Error;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{
    (void)c;
    (void)s;
    (void)b;
    (void)n;
    return fmi2Error;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s)
{
    (void)c;
    (void)b;
    (void)n;
    (void)s;
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vu[],
                                        size_t nu, const fmi2ValueReference vk[], size_t nk,
                                        const fmi2Real dvk[], fmi2Real dvu[])
{
    (void)c;
    (void)vu;
    (void)nu;
    (void)vk;
    (void)nk;
    (void)dvk;
    (void)dvu;
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)c;
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    (void)c;
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fmi2Error;
}

#endif /* ECOGEAR_FMI2_COMMON_H */
