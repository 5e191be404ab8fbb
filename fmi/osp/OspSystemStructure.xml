<?xml version="1.0" encoding="utf-8"?>
<!-- The paper's loop (Moe et al., ACC 2014) as an OSP system of our three FMUs. Make the FMUs
     beside this file first with `cosim fmu export` (docs/fmi.md, which shows the commands),
     then run it with cosim-cli or libcosimpy (fmi/osp/run_loop.py). Every input is connected
     by name to the output of the same name. -->
<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">
  <StartTime>0.0</StartTime>
  <BaseStepSize>0.05</BaseStepSize>
  <Algorithm>fixedStep</Algorithm>
  <Simulators>
    <Simulator name="plant" source="plant.fmu"/>
    <Simulator name="observer" source="observer.fmu"/>
    <Simulator name="controller" source="controller.fmu"/>
  </Simulators>
  <Connections>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.x"/>
      <Variable simulator="observer" name="measurement.x"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.y"/>
      <Variable simulator="observer" name="measurement.y"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.psi"/>
      <Variable simulator="observer" name="measurement.psi"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.u_r"/>
      <Variable simulator="observer" name="measurement.u_r"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.v_r"/>
      <Variable simulator="observer" name="measurement.v_r"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.r"/>
      <Variable simulator="observer" name="measurement.r"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.x"/>
      <Variable simulator="controller" name="measurement.x"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.y"/>
      <Variable simulator="controller" name="measurement.y"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.psi"/>
      <Variable simulator="controller" name="measurement.psi"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.u_r"/>
      <Variable simulator="controller" name="measurement.u_r"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.v_r"/>
      <Variable simulator="controller" name="measurement.v_r"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="plant" name="measurement.r"/>
      <Variable simulator="controller" name="measurement.r"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="observer" name="estimate.x_hat"/>
      <Variable simulator="controller" name="estimate.x_hat"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="observer" name="estimate.y_hat"/>
      <Variable simulator="controller" name="estimate.y_hat"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="observer" name="estimate.vx_hat"/>
      <Variable simulator="controller" name="estimate.vx_hat"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="observer" name="estimate.vy_hat"/>
      <Variable simulator="controller" name="estimate.vy_hat"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="observer" name="estimate.vx_hat_dot"/>
      <Variable simulator="controller" name="estimate.vx_hat_dot"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="observer" name="estimate.vy_hat_dot"/>
      <Variable simulator="controller" name="estimate.vy_hat_dot"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="observer" name="estimate.saturated"/>
      <Variable simulator="controller" name="estimate.saturated"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="controller" name="command.thrust"/>
      <Variable simulator="plant" name="command.thrust"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="controller" name="command.rudder"/>
      <Variable simulator="plant" name="command.rudder"/>
    </VariableConnection>
  </Connections>
</OspSystemStructure>
