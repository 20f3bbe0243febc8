<!-- Franka Emika Panda for MuJoCo, written from the kinematic (modified DH) and inertial
     parameters of roboticstoolbox-python's models.DH.Panda (the model stableds.sim.PandaArm
     simulates), so that the two agree: each body is the DH link frame i, placed at
     Rx(alpha_(i-1)) Dx(a_(i-1)) Dz(d_i) in its parent, joint i about its z axis; masses,
     centres of mass and inertia tensors (about the centre of mass, link frame) are the DH
     model's; the "tool" site is its tool frame (0.103 m along z, turned -45 deg about z).
     No friction, no armature, no joint damping (the DH model has none). The capsule geoms
     (link frame to centre of mass) are for looks and contacts only: massless here
     (inertial elements set the dynamics, inertiafromgeom="false"); a 2 cm sphere marks the
     tool point. A table top
     (0.8 m x 1.2 m at z = 0, 0.5 m in front of the base) is what the end effector can touch.
     tests/test_sim_mujoco.py checks forward kinematics, Jacobian, mass matrix and gravity
     torques against roboticstoolbox. -->
<mujoco model="panda-dh">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler"/>
  <default>
    <geom contype="1" conaffinity="0" mass="0"/>
    <joint damping="0" armature="0" frictionloss="0"/>
  </default>
  <worldbody>
    <geom name="table" type="box" pos="0.5 0 -0.02" size="0.4 0.6 0.02" rgba="0.6 0.45 0.3 1"
          contype="0" conaffinity="1"/>
    <body name="base" pos="0 0 0">
        <body name="link1" pos="0 0 0.333" quat="1 0 0 0">
          <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
          <inertial pos="0.003875 0.002081 0" mass="4.970684" fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
          <geom type="capsule" fromto="0 0 0 0.003875 0.002081 0" size="0.04" rgba="0.9 0.9 0.9 1"/>
            <body name="link2" pos="0 0 0" quat="0.7071067812 -0.7071067812 0 0">
              <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628"/>
              <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926" fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
              <geom type="capsule" fromto="0 0 0 -0.003141 -0.02872 0.003495" size="0.04" rgba="0.9 0.9 0.9 1"/>
                <body name="link3" pos="0 -0.316 0" quat="0.7071067812 0.7071067812 0 0">
                  <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
                  <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604" fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
                  <geom type="capsule" fromto="0 0 0 0.027518 0.039252 -0.066502" size="0.04" rgba="0.9 0.9 0.9 1"/>
                    <body name="link4" pos="0.0825 0 0" quat="0.7071067812 0.7071067812 0 0">
                      <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
                      <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895" fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
                      <geom type="capsule" fromto="0 0 0 -0.05317 0.104419 0.027454" size="0.04" rgba="0.9 0.9 0.9 1"/>
                        <body name="link5" pos="-0.0825 0.384 0" quat="0.7071067812 -0.7071067812 0 0">
                          <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973"/>
                          <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946" fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                          <geom type="capsule" fromto="0 0 0 -0.011953 0.041065 -0.038437" size="0.04" rgba="0.9 0.9 0.9 1"/>
                            <body name="link6" pos="0 0 0" quat="0.7071067812 0.7071067812 0 0">
                              <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525"/>
                              <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555" fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                              <geom type="capsule" fromto="0 0 0 0.060149 -0.014117 -0.010517" size="0.04" rgba="0.9 0.9 0.9 1"/>
                                <body name="link7" pos="0.088 -0.107 0" quat="0.7071067812 0.7071067812 0 0">
                                  <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973"/>
                                  <inertial pos="0.010517 -0.004252 -0.045403" mass="0.735522" fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                                  <geom type="capsule" fromto="0 0 0 0.010517 -0.004252 -0.045403" size="0.04" rgba="0.9 0.9 0.9 1"/>
                                    <geom name="hand" type="sphere" pos="0 0 0.103" size="0.02" rgba="0.3 0.3 0.3 1"/>
                                    <site name="tool" pos="0 0 0.103" quat="0.9238795325 0 0 -0.3826834324" size="0.01"/>
                                </body>
                            </body>
                        </body>
                    </body>
                </body>
            </body>
        </body>
    </body>
  </worldbody>
</mujoco>
