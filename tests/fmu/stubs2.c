/* The FMI 2.0 functions tests/fmu/simple_ecs.c does not implement: fmpy binds every one
 * when it loads an FMU, so each must exist. None is called; each returns Error (3).
 * No FMI header here: the symbols only have to exist. */
int fmi2CancelStep(void) { return 3; }
int fmi2CompletedIntegratorStep(void) { return 3; }
int fmi2DeSerializeFMUstate(void) { return 3; }
int fmi2EnterContinuousTimeMode(void) { return 3; }
int fmi2EnterEventMode(void) { return 3; }
int fmi2FreeFMUstate(void) { return 3; }
int fmi2GetBooleanStatus(void) { return 3; }
int fmi2GetBoolean(void) { return 3; }
int fmi2GetContinuousStates(void) { return 3; }
int fmi2GetDerivatives(void) { return 3; }
int fmi2GetDirectionalDerivative(void) { return 3; }
int fmi2GetEventIndicators(void) { return 3; }
int fmi2GetFMUstate(void) { return 3; }
int fmi2GetIntegerStatus(void) { return 3; }
int fmi2GetInteger(void) { return 3; }
int fmi2GetNominalsOfContinuousStates(void) { return 3; }
int fmi2GetRealOutputDerivatives(void) { return 3; }
int fmi2GetRealStatus(void) { return 3; }
int fmi2GetStringStatus(void) { return 3; }
int fmi2GetString(void) { return 3; }
int fmi2NewDiscreteStates(void) { return 3; }
int fmi2SerializeFMUstate(void) { return 3; }
int fmi2SerializedFMUstateSize(void) { return 3; }
int fmi2SetBoolean(void) { return 3; }
int fmi2SetContinuousStates(void) { return 3; }
int fmi2SetFMUstate(void) { return 3; }
int fmi2SetInteger(void) { return 3; }
int fmi2SetRealInputDerivatives(void) { return 3; }
int fmi2SetString(void) { return 3; }
int fmi2SetTime(void) { return 3; }
