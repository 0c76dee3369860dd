<?xml version="1.0" encoding="UTF-8"?>
<!-- Hand-written for tests/runtime/fake_model.c (damped oscillator).
     Value references follow model_interface.h: parameters 0..3, states 4..5,
     derivatives 6..7, outputs 8. -->
<fmiModelDescription
  fmiVersion="2.0"
  modelName="fake_oscillator"
  guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
  description="Damped oscillator m*x'' = -k*x - c*x' (runtime test model)"
  generationTool="hand-written"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">

  <ModelExchange
    modelIdentifier="fake_oscillator"
    needsExecutionTool="false"
    completedIntegratorStepNotNeeded="true"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="false"/>

  <LogCategories>
    <Category name="logStatusError" description="Errors: why a call returned fmi2Error (always logged)"/>
    <Category name="logStatusWarning" description="Warnings"/>
    <Category name="logSingularLinearSystems" description="Singular or ill-conditioned linear systems"/>
    <Category name="logNonlinearSystems" description="Iterations of nonlinear systems"/>
    <Category name="logCalls" description="Calls of FMI functions and their arguments"/>
    <Category name="logAll" description="All of the above"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="10" tolerance="1e-8"/>

  <ModelVariables>
    <!-- 1 --> <ScalarVariable name="m" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="mass">
      <Real start="1"/>
    </ScalarVariable>
    <!-- 2 --> <ScalarVariable name="k" valueReference="1" causality="parameter" variability="fixed" initial="exact" description="spring constant">
      <Real start="4"/>
    </ScalarVariable>
    <!-- 3 --> <ScalarVariable name="c" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="damping constant">
      <Real start="0.4"/>
    </ScalarVariable>
    <!-- 4 --> <ScalarVariable name="x0" valueReference="3" causality="parameter" variability="fixed" initial="exact" description="initial position">
      <Real start="1"/>
    </ScalarVariable>
    <!-- 5 --> <ScalarVariable name="x" valueReference="4" causality="output" variability="continuous" initial="calculated" description="position">
      <Real/>
    </ScalarVariable>
    <!-- 6 --> <ScalarVariable name="v" valueReference="5" causality="output" variability="continuous" initial="calculated" description="velocity">
      <Real/>
    </ScalarVariable>
    <!-- 7 --> <ScalarVariable name="der(x)" valueReference="6" causality="local" variability="continuous" initial="calculated">
      <Real derivative="5"/>
    </ScalarVariable>
    <!-- 8 --> <ScalarVariable name="der(v)" valueReference="7" causality="local" variability="continuous" initial="calculated">
      <Real derivative="6"/>
    </ScalarVariable>
    <!-- 9 --> <ScalarVariable name="energy" valueReference="8" causality="output" variability="continuous" initial="calculated" description="kinetic plus potential energy">
      <Real/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="9"/>
    </Outputs>
    <Derivatives>
      <Unknown index="7"/>
      <Unknown index="8"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
