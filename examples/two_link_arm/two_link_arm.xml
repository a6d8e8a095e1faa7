<!-- A planar two-link arm (seen from above, no gravity) whose fingertip must reach a target.
     Its task YAML (reach.yaml) names the sensors below as the reward and the cost. -->
<mujoco model="two_link_arm">
  <compiler angle="radian"/>
  <option timestep="0.01" gravity="0 0 0" integrator="RK4"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="1" armature="0.01"/>
    <geom type="capsule" size="0.01" rgba="0.2 0.5 0.8 1" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="ground" type="plane" size="0.3 0.3 0.01" rgba="0.9 0.9 0.9 1"/>
    <body name="upper" pos="0 0 0.01">
      <joint name="shoulder"/>
      <geom fromto="0 0 0 0.1 0 0"/>
      <body name="lower" pos="0.1 0 0">
        <joint name="elbow" range="-3 3" limited="true"/>
        <geom fromto="0 0 0 0.1 0 0"/>
        <site name="fingertip" pos="0.1 0 0" size="0.01"/>
      </body>
    </body>
    <site name="target" pos="0.05 0.15 0.01" size="0.01" rgba="0.9 0.2 0.2 1"/>
  </worldbody>
  <actuator>
    <motor name="shoulder_motor" joint="shoulder" gear="2" ctrlrange="-1 1"/>
    <motor name="elbow_motor" joint="elbow" gear="2" ctrlrange="-1 1"/>
  </actuator>
  <sensor>
    <jointpos name="shoulder_angle" joint="shoulder"/>
    <jointpos name="elbow_angle" joint="elbow"/>
    <jointvel name="shoulder_speed" joint="shoulder"/>
    <jointvel name="elbow_speed" joint="elbow"/>
    <framepos name="tip_to_target" objtype="site" objname="fingertip"
              reftype="site" refname="target"/>
  </sensor>
</mujoco>
