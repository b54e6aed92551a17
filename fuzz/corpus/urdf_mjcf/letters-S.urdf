<?xml version="1.0"?>
<robot name="letters-S-0000">
  <link name="cube00">
    <contact>
      <lateral_friction value="0.24997419744858435"/>
    </contact>
    <inertial>
      <origin xyz="-0.033352618937553216 -0.044470158583404286 0.009482083232099153" rpy="0 -0 0"/>
      <mass value="0.0007688101584341645"/>
      <inertia ixx="0.00000004608243088311399" ixy="0" ixz="0" iyy="0.00000004608243088311399" iyz="0" izz="0.00000004608243088311399"/>
    </inertial>
    <visual>
      <origin xyz="-0.033352618937553216 -0.044470158583404286 0.009482083232099153" rpy="0 -0 0"/>
      <geometry><box size="0.018964166464198306 0.018964166464198306 0.018964166464198306"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.033352618937553216 -0.044470158583404286 0.009482083232099153" rpy="0 -0 0"/>
      <geometry><box size="0.018964166464198306 0.018964166464198306 0.018964166464198306"/></geometry>
    </collision>
  </link>
  <link name="cube01">
    <contact>
      <lateral_friction value="1.3797415496647032"/>
    </contact>
    <inertial>
      <origin xyz="-0.033352618937553216 0 0.010600494516035567" rpy="0 -0 0"/>
      <mass value="0.1583492813443461"/>
      <inertia ixx="0.000011862523588841298" ixy="0" ixz="0" iyy="0.000011862523588841298" iyz="0" izz="0.000011862523588841298"/>
    </inertial>
    <visual>
      <origin xyz="-0.033352618937553216 0 0.010600494516035567" rpy="0 -0 0"/>
      <geometry><box size="0.021200989032071134 0.021200989032071134 0.021200989032071134"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.033352618937553216 0 0.010600494516035567" rpy="0 -0 0"/>
      <geometry><box size="0.021200989032071134 0.021200989032071134 0.021200989032071134"/></geometry>
    </collision>
  </link>
  <link name="cube02">
    <contact>
      <lateral_friction value="0.7461668955997509"/>
    </contact>
    <inertial>
      <origin xyz="-0.033352618937553216 0.022235079291702143 0.0104277307884568" rpy="0 -0 0"/>
      <mass value="0.0004583219979170976"/>
      <inertia ixx="0.00000003322454670297775" ixy="0" ixz="0" iyy="0.00000003322454670297775" iyz="0" izz="0.00000003322454670297775"/>
    </inertial>
    <visual>
      <origin xyz="-0.033352618937553216 0.022235079291702143 0.0104277307884568" rpy="0 -0 0"/>
      <geometry><box size="0.0208554615769136 0.0208554615769136 0.0208554615769136"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.033352618937553216 0.022235079291702143 0.0104277307884568" rpy="0 -0 0"/>
      <geometry><box size="0.0208554615769136 0.0208554615769136 0.0208554615769136"/></geometry>
    </collision>
  </link>
  <link name="cube03">
    <contact>
      <lateral_friction value="0.5173893286593699"/>
    </contact>
    <inertial>
      <origin xyz="-0.033352618937553216 0.044470158583404286 0.009687870743412434" rpy="0 -0 0"/>
      <mass value="0.00048640544402484595"/>
      <inertia ixx="0.000000030434336600568774" ixy="0" ixz="0" iyy="0.000000030434336600568774" iyz="0" izz="0.000000030434336600568774"/>
    </inertial>
    <visual>
      <origin xyz="-0.033352618937553216 0.044470158583404286 0.009687870743412434" rpy="0 -0 0"/>
      <geometry><box size="0.019375741486824867 0.019375741486824867 0.019375741486824867"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.033352618937553216 0.044470158583404286 0.009687870743412434" rpy="0 -0 0"/>
      <geometry><box size="0.019375741486824867 0.019375741486824867 0.019375741486824867"/></geometry>
    </collision>
  </link>
  <link name="cube04">
    <contact>
      <lateral_friction value="1.4030964729027204"/>
    </contact>
    <inertial>
      <origin xyz="-0.011117539645851071 -0.044470158583404286 0.010439735124412972" rpy="0 -0 0"/>
      <mass value="0.015100678377484772"/>
      <inertia ixx="0.0000010971958560118365" ixy="0" ixz="0" iyy="0.0000010971958560118365" iyz="0" izz="0.0000010971958560118365"/>
    </inertial>
    <visual>
      <origin xyz="-0.011117539645851071 -0.044470158583404286 0.010439735124412972" rpy="0 -0 0"/>
      <geometry><box size="0.020879470248825943 0.020879470248825943 0.020879470248825943"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.011117539645851071 -0.044470158583404286 0.010439735124412972" rpy="0 -0 0"/>
      <geometry><box size="0.020879470248825943 0.020879470248825943 0.020879470248825943"/></geometry>
    </collision>
  </link>
  <link name="cube05">
    <contact>
      <lateral_friction value="1.465068129612947"/>
    </contact>
    <inertial>
      <origin xyz="-0.011117539645851071 0 0.010516609022943033" rpy="0 -0 0"/>
      <mass value="0.0004031542470392295"/>
      <inertia ixx="0.000000029725655273982353" ixy="0" ixz="0" iyy="0.000000029725655273982353" iyz="0" izz="0.000000029725655273982353"/>
    </inertial>
    <visual>
      <origin xyz="-0.011117539645851071 0 0.010516609022943033" rpy="0 -0 0"/>
      <geometry><box size="0.021033218045886065 0.021033218045886065 0.021033218045886065"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.011117539645851071 0 0.010516609022943033" rpy="0 -0 0"/>
      <geometry><box size="0.021033218045886065 0.021033218045886065 0.021033218045886065"/></geometry>
    </collision>
  </link>
  <link name="cube06">
    <contact>
      <lateral_friction value="1.1969355205354981"/>
    </contact>
    <inertial>
      <origin xyz="-0.011117539645851071 0.044470158583404286 0.009720563121213053" rpy="0 -0 0"/>
      <mass value="0.0425166778460026"/>
      <inertia ixx="0.0000026782487620052814" ixy="0" ixz="0" iyy="0.0000026782487620052814" iyz="0" izz="0.0000026782487620052814"/>
    </inertial>
    <visual>
      <origin xyz="-0.011117539645851071 0.044470158583404286 0.009720563121213053" rpy="0 -0 0"/>
      <geometry><box size="0.019441126242426107 0.019441126242426107 0.019441126242426107"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.011117539645851071 0.044470158583404286 0.009720563121213053" rpy="0 -0 0"/>
      <geometry><box size="0.019441126242426107 0.019441126242426107 0.019441126242426107"/></geometry>
    </collision>
  </link>
  <link name="cube07">
    <contact>
      <lateral_friction value="0.537804676221087"/>
    </contact>
    <inertial>
      <origin xyz="0.011117539645851071 -0.044470158583404286 0.010673135179257762" rpy="0 -0 0"/>
      <mass value="0.001332636403069502"/>
      <inertia ixx="0.00000010120557424061375" ixy="0" ixz="0" iyy="0.00000010120557424061375" iyz="0" izz="0.00000010120557424061375"/>
    </inertial>
    <visual>
      <origin xyz="0.011117539645851071 -0.044470158583404286 0.010673135179257762" rpy="0 -0 0"/>
      <geometry><box size="0.021346270358515523 0.021346270358515523 0.021346270358515523"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.011117539645851071 -0.044470158583404286 0.010673135179257762" rpy="0 -0 0"/>
      <geometry><box size="0.021346270358515523 0.021346270358515523 0.021346270358515523"/></geometry>
    </collision>
  </link>
  <link name="cube08">
    <contact>
      <lateral_friction value="1.393337213457303"/>
    </contact>
    <inertial>
      <origin xyz="0.011117539645851071 0 0.010682238050040668" rpy="0 -0 0"/>
      <mass value="0.00210619240107129"/>
      <inertia ixx="0.00000016022537111759728" ixy="0" ixz="0" iyy="0.00000016022537111759728" iyz="0" izz="0.00000016022537111759728"/>
    </inertial>
    <visual>
      <origin xyz="0.011117539645851071 0 0.010682238050040668" rpy="0 -0 0"/>
      <geometry><box size="0.021364476100081336 0.021364476100081336 0.021364476100081336"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.011117539645851071 0 0.010682238050040668" rpy="0 -0 0"/>
      <geometry><box size="0.021364476100081336 0.021364476100081336 0.021364476100081336"/></geometry>
    </collision>
  </link>
  <link name="cube09">
    <contact>
      <lateral_friction value="0.8616702234833125"/>
    </contact>
    <inertial>
      <origin xyz="0.011117539645851071 0.044470158583404286 0.010325651964597478" rpy="0 -0 0"/>
      <mass value="0.04156030483740503"/>
      <inertia ixx="0.0000029540812128644846" ixy="0" ixz="0" iyy="0.0000029540812128644846" iyz="0" izz="0.0000029540812128644846"/>
    </inertial>
    <visual>
      <origin xyz="0.011117539645851071 0.044470158583404286 0.010325651964597478" rpy="0 -0 0"/>
      <geometry><box size="0.020651303929194956 0.020651303929194956 0.020651303929194956"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.011117539645851071 0.044470158583404286 0.010325651964597478" rpy="0 -0 0"/>
      <geometry><box size="0.020651303929194956 0.020651303929194956 0.020651303929194956"/></geometry>
    </collision>
  </link>
  <link name="cube10">
    <contact>
      <lateral_friction value="1.1962890294432518"/>
    </contact>
    <inertial>
      <origin xyz="0.033352618937553216 -0.044470158583404286 0.009480327389977136" rpy="0 -0 0"/>
      <mass value="0.01661456013113128"/>
      <inertia ixx="0.000000995506865587192" ixy="0" ixz="0" iyy="0.000000995506865587192" iyz="0" izz="0.000000995506865587192"/>
    </inertial>
    <visual>
      <origin xyz="0.033352618937553216 -0.044470158583404286 0.009480327389977136" rpy="0 -0 0"/>
      <geometry><box size="0.01896065477995427 0.01896065477995427 0.01896065477995427"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.033352618937553216 -0.044470158583404286 0.009480327389977136" rpy="0 -0 0"/>
      <geometry><box size="0.01896065477995427 0.01896065477995427 0.01896065477995427"/></geometry>
    </collision>
  </link>
  <link name="cube11">
    <contact>
      <lateral_friction value="0.15847838422344426"/>
    </contact>
    <inertial>
      <origin xyz="0.033352618937553216 -0.022235079291702143 0.010263273774126176" rpy="0 -0 0"/>
      <mass value="0.0788193511143454"/>
      <inertia ixx="0.000005534946456184079" ixy="0" ixz="0" iyy="0.000005534946456184079" iyz="0" izz="0.000005534946456184079"/>
    </inertial>
    <visual>
      <origin xyz="0.033352618937553216 -0.022235079291702143 0.010263273774126176" rpy="0 -0 0"/>
      <geometry><box size="0.020526547548252352 0.020526547548252352 0.020526547548252352"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.033352618937553216 -0.022235079291702143 0.010263273774126176" rpy="0 -0 0"/>
      <geometry><box size="0.020526547548252352 0.020526547548252352 0.020526547548252352"/></geometry>
    </collision>
  </link>
  <link name="cube12">
    <contact>
      <lateral_friction value="0.8177192176569579"/>
    </contact>
    <inertial>
      <origin xyz="0.033352618937553216 0 0.009526012405184022" rpy="0 -0 0"/>
      <mass value="0.0012992089154805978"/>
      <inertia ixx="0.00000007859773276764416" ixy="0" ixz="0" iyy="0.00000007859773276764416" iyz="0" izz="0.00000007859773276764416"/>
    </inertial>
    <visual>
      <origin xyz="0.033352618937553216 0 0.009526012405184022" rpy="0 -0 0"/>
      <geometry><box size="0.019052024810368044 0.019052024810368044 0.019052024810368044"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.033352618937553216 0 0.009526012405184022" rpy="0 -0 0"/>
      <geometry><box size="0.019052024810368044 0.019052024810368044 0.019052024810368044"/></geometry>
    </collision>
  </link>
  <link name="cube13">
    <contact>
      <lateral_friction value="0.9496488160077996"/>
    </contact>
    <inertial>
      <origin xyz="0.033352618937553216 0.044470158583404286 0.009631086137884754" rpy="0 -0 0"/>
      <mass value="0.04282724742434452"/>
      <inertia ixx="0.0000026483747440329117" ixy="0" ixz="0" iyy="0.0000026483747440329117" iyz="0" izz="0.0000026483747440329117"/>
    </inertial>
    <visual>
      <origin xyz="0.033352618937553216 0.044470158583404286 0.009631086137884754" rpy="0 -0 0"/>
      <geometry><box size="0.01926217227576951 0.01926217227576951 0.01926217227576951"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.033352618937553216 0.044470158583404286 0.009631086137884754" rpy="0 -0 0"/>
      <geometry><box size="0.01926217227576951 0.01926217227576951 0.01926217227576951"/></geometry>
    </collision>
  </link>
  <joint name="cube00_to_cube01" type="fixed">
    <parent link="cube00"/>
    <child link="cube01"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube02" type="fixed">
    <parent link="cube00"/>
    <child link="cube02"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube03" type="fixed">
    <parent link="cube00"/>
    <child link="cube03"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube04" type="fixed">
    <parent link="cube00"/>
    <child link="cube04"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube05" type="fixed">
    <parent link="cube00"/>
    <child link="cube05"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube06" type="fixed">
    <parent link="cube00"/>
    <child link="cube06"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube07" type="fixed">
    <parent link="cube00"/>
    <child link="cube07"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube08" type="fixed">
    <parent link="cube00"/>
    <child link="cube08"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube09" type="fixed">
    <parent link="cube00"/>
    <child link="cube09"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube10" type="fixed">
    <parent link="cube00"/>
    <child link="cube10"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube11" type="fixed">
    <parent link="cube00"/>
    <child link="cube11"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube12" type="fixed">
    <parent link="cube00"/>
    <child link="cube12"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="cube00_to_cube13" type="fixed">
    <parent link="cube00"/>
    <child link="cube13"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
