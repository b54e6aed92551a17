<?xml version="1.0"?>
<robot name="letters-G-0001">
  <link name="cube00">
    <contact>
      <lateral_friction value="0.6173864794762984"/>
    </contact>
    <inertial>
      <origin xyz="-0.03491589100439745 -0.0465545213391966 0.00990732001148263" rpy="0 -0 0"/>
      <mass value="0.008460305441720752"/>
      <inertia ixx="0.0000005536141296139643" ixy="0" ixz="0" iyy="0.0000005536141296139643" iyz="0" izz="0.0000005536141296139643"/>
    </inertial>
    <visual>
      <origin xyz="-0.03491589100439745 -0.0465545213391966 0.00990732001148263" rpy="0 -0 0"/>
      <geometry><box size="0.01981464002296526 0.01981464002296526 0.01981464002296526"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.03491589100439745 -0.0465545213391966 0.00990732001148263" rpy="0 -0 0"/>
      <geometry><box size="0.01981464002296526 0.01981464002296526 0.01981464002296526"/></geometry>
    </collision>
  </link>
  <link name="cube01">
    <contact>
      <lateral_friction value="0.4743571306093975"/>
    </contact>
    <inertial>
      <origin xyz="-0.03491589100439745 -0.0232772606695983 0.010772603147201775" rpy="0 -0 0"/>
      <mass value="0.009227044647035271"/>
      <inertia ixx="0.0000007138594043209905" ixy="0" ixz="0" iyy="0.0000007138594043209905" iyz="0" izz="0.0000007138594043209905"/>
    </inertial>
    <visual>
      <origin xyz="-0.03491589100439745 -0.0232772606695983 0.010772603147201775" rpy="0 -0 0"/>
      <geometry><box size="0.02154520629440355 0.02154520629440355 0.02154520629440355"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.03491589100439745 -0.0232772606695983 0.010772603147201775" rpy="0 -0 0"/>
      <geometry><box size="0.02154520629440355 0.02154520629440355 0.02154520629440355"/></geometry>
    </collision>
  </link>
  <link name="cube02">
    <contact>
      <lateral_friction value="0.6660262717840715"/>
    </contact>
    <inertial>
      <origin xyz="-0.03491589100439745 0 0.010641442122705173" rpy="0 -0 0"/>
      <mass value="0.053837877261085666"/>
      <inertia ixx="0.000004064411238869589" ixy="0" ixz="0" iyy="0.000004064411238869589" iyz="0" izz="0.000004064411238869589"/>
    </inertial>
    <visual>
      <origin xyz="-0.03491589100439745 0 0.010641442122705173" rpy="0 -0 0"/>
      <geometry><box size="0.021282884245410347 0.021282884245410347 0.021282884245410347"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.03491589100439745 0 0.010641442122705173" rpy="0 -0 0"/>
      <geometry><box size="0.021282884245410347 0.021282884245410347 0.021282884245410347"/></geometry>
    </collision>
  </link>
  <link name="cube03">
    <contact>
      <lateral_friction value="1.1860953338428457"/>
    </contact>
    <inertial>
      <origin xyz="-0.03491589100439745 0.0232772606695983 0.0102032510701184" rpy="0 -0 0"/>
      <mass value="0.08646365395581498"/>
      <inertia ixx="0.000006000942599487737" ixy="0" ixz="0" iyy="0.000006000942599487737" iyz="0" izz="0.000006000942599487737"/>
    </inertial>
    <visual>
      <origin xyz="-0.03491589100439745 0.0232772606695983 0.0102032510701184" rpy="0 -0 0"/>
      <geometry><box size="0.0204065021402368 0.0204065021402368 0.0204065021402368"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.03491589100439745 0.0232772606695983 0.0102032510701184" rpy="0 -0 0"/>
      <geometry><box size="0.0204065021402368 0.0204065021402368 0.0204065021402368"/></geometry>
    </collision>
  </link>
  <link name="cube04">
    <contact>
      <lateral_friction value="0.3422311023794817"/>
    </contact>
    <inertial>
      <origin xyz="-0.03491589100439745 0.0465545213391966 0.011304644698787576" rpy="0 -0 0"/>
      <mass value="0.000585403625335441"/>
      <inertia ixx="0.00000004987443431961826" ixy="0" ixz="0" iyy="0.00000004987443431961826" iyz="0" izz="0.00000004987443431961826"/>
    </inertial>
    <visual>
      <origin xyz="-0.03491589100439745 0.0465545213391966 0.011304644698787576" rpy="0 -0 0"/>
      <geometry><box size="0.02260928939757515 0.02260928939757515 0.02260928939757515"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.03491589100439745 0.0465545213391966 0.011304644698787576" rpy="0 -0 0"/>
      <geometry><box size="0.02260928939757515 0.02260928939757515 0.02260928939757515"/></geometry>
    </collision>
  </link>
  <link name="cube05">
    <contact>
      <lateral_friction value="0.4847579137926526"/>
    </contact>
    <inertial>
      <origin xyz="-0.01163863033479915 -0.0465545213391966 0.010271198582251574" rpy="0 -0 0"/>
      <mass value="0.00883713547853897"/>
      <inertia ixx="0.000000621530586455215" ixy="0" ixz="0" iyy="0.000000621530586455215" iyz="0" izz="0.000000621530586455215"/>
    </inertial>
    <visual>
      <origin xyz="-0.01163863033479915 -0.0465545213391966 0.010271198582251574" rpy="0 -0 0"/>
      <geometry><box size="0.020542397164503148 0.020542397164503148 0.020542397164503148"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.01163863033479915 -0.0465545213391966 0.010271198582251574" rpy="0 -0 0"/>
      <geometry><box size="0.020542397164503148 0.020542397164503148 0.020542397164503148"/></geometry>
    </collision>
  </link>
  <link name="cube06">
    <contact>
      <lateral_friction value="0.6267788691524088"/>
    </contact>
    <inertial>
      <origin xyz="-0.01163863033479915 0.0465545213391966 0.009945276646513108" rpy="0 -0 0"/>
      <mass value="0.06356780239286028"/>
      <inertia ixx="0.00000419159849059969" ixy="0" ixz="0" iyy="0.00000419159849059969" iyz="0" izz="0.00000419159849059969"/>
    </inertial>
    <visual>
      <origin xyz="-0.01163863033479915 0.0465545213391966 0.009945276646513108" rpy="0 -0 0"/>
      <geometry><box size="0.019890553293026216 0.019890553293026216 0.019890553293026216"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.01163863033479915 0.0465545213391966 0.009945276646513108" rpy="0 -0 0"/>
      <geometry><box size="0.019890553293026216 0.019890553293026216 0.019890553293026216"/></geometry>
    </collision>
  </link>
  <link name="cube07">
    <contact>
      <lateral_friction value="0.7395532732511013"/>
    </contact>
    <inertial>
      <origin xyz="0.01163863033479915 -0.0465545213391966 0.011359560855539132" rpy="0 -0 0"/>
      <mass value="0.17823814616495492"/>
      <inertia ixx="0.000015333188770112277" ixy="0" ixz="0" iyy="0.000015333188770112277" iyz="0" izz="0.000015333188770112277"/>
    </inertial>
    <visual>
      <origin xyz="0.01163863033479915 -0.0465545213391966 0.011359560855539132" rpy="0 -0 0"/>
      <geometry><box size="0.022719121711078264 0.022719121711078264 0.022719121711078264"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01163863033479915 -0.0465545213391966 0.011359560855539132" rpy="0 -0 0"/>
      <geometry><box size="0.022719121711078264 0.022719121711078264 0.022719121711078264"/></geometry>
    </collision>
  </link>
  <link name="cube08">
    <contact>
      <lateral_friction value="0.7474758453140827"/>
    </contact>
    <inertial>
      <origin xyz="0.01163863033479915 0 0.010654324974724102" rpy="0 -0 0"/>
      <mass value="0.0005955125904959671"/>
      <inertia ixx="0.00000004506626514856115" ixy="0" ixz="0" iyy="0.00000004506626514856115" iyz="0" izz="0.00000004506626514856115"/>
    </inertial>
    <visual>
      <origin xyz="0.01163863033479915 0 0.010654324974724102" rpy="0 -0 0"/>
      <geometry><box size="0.021308649949448203 0.021308649949448203 0.021308649949448203"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01163863033479915 0 0.010654324974724102" rpy="0 -0 0"/>
      <geometry><box size="0.021308649949448203 0.021308649949448203 0.021308649949448203"/></geometry>
    </collision>
  </link>
  <link name="cube09">
    <contact>
      <lateral_friction value="0.7691206377917902"/>
    </contact>
    <inertial>
      <origin xyz="0.01163863033479915 0.0465545213391966 0.011611094602353789" rpy="0 -0 0"/>
      <mass value="0.058931496659469305"/>
      <inertia ixx="0.0000052966654024586346" ixy="0" ixz="0" iyy="0.0000052966654024586346" iyz="0" izz="0.0000052966654024586346"/>
    </inertial>
    <visual>
      <origin xyz="0.01163863033479915 0.0465545213391966 0.011611094602353789" rpy="0 -0 0"/>
      <geometry><box size="0.023222189204707578 0.023222189204707578 0.023222189204707578"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01163863033479915 0.0465545213391966 0.011611094602353789" rpy="0 -0 0"/>
      <geometry><box size="0.023222189204707578 0.023222189204707578 0.023222189204707578"/></geometry>
    </collision>
  </link>
  <link name="cube10">
    <contact>
      <lateral_friction value="0.1354985104804663"/>
    </contact>
    <inertial>
      <origin xyz="0.03491589100439745 -0.0465545213391966 0.010673108110540277" rpy="0 -0 0"/>
      <mass value="0.0012749836225228392"/>
      <inertia ixx="0.00000009682670746559657" ixy="0" ixz="0" iyy="0.00000009682670746559657" iyz="0" izz="0.00000009682670746559657"/>
    </inertial>
    <visual>
      <origin xyz="0.03491589100439745 -0.0465545213391966 0.010673108110540277" rpy="0 -0 0"/>
      <geometry><box size="0.021346216221080554 0.021346216221080554 0.021346216221080554"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.03491589100439745 -0.0465545213391966 0.010673108110540277" rpy="0 -0 0"/>
      <geometry><box size="0.021346216221080554 0.021346216221080554 0.021346216221080554"/></geometry>
    </collision>
  </link>
  <link name="cube11">
    <contact>
      <lateral_friction value="1.0077662238931817"/>
    </contact>
    <inertial>
      <origin xyz="0.03491589100439745 -0.0232772606695983 0.010224560994462558" rpy="0 -0 0"/>
      <mass value="0.006539240747260186"/>
      <inertia ixx="0.00000045574866754034775" ixy="0" ixz="0" iyy="0.00000045574866754034775" iyz="0" izz="0.00000045574866754034775"/>
    </inertial>
    <visual>
      <origin xyz="0.03491589100439745 -0.0232772606695983 0.010224560994462558" rpy="0 -0 0"/>
      <geometry><box size="0.020449121988925116 0.020449121988925116 0.020449121988925116"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.03491589100439745 -0.0232772606695983 0.010224560994462558" rpy="0 -0 0"/>
      <geometry><box size="0.020449121988925116 0.020449121988925116 0.020449121988925116"/></geometry>
    </collision>
  </link>
  <link name="cube12">
    <contact>
      <lateral_friction value="1.1441846779872527"/>
    </contact>
    <inertial>
      <origin xyz="0.03491589100439745 0 0.010382505121209848" rpy="0 -0 0"/>
      <mass value="0.055673082882338375"/>
      <inertia ixx="0.00000400090574176687" ixy="0" ixz="0" iyy="0.00000400090574176687" iyz="0" izz="0.00000400090574176687"/>
    </inertial>
    <visual>
      <origin xyz="0.03491589100439745 0 0.010382505121209848" rpy="0 -0 0"/>
      <geometry><box size="0.020765010242419696 0.020765010242419696 0.020765010242419696"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.03491589100439745 0 0.010382505121209848" rpy="0 -0 0"/>
      <geometry><box size="0.020765010242419696 0.020765010242419696 0.020765010242419696"/></geometry>
    </collision>
  </link>
  <link name="cube13">
    <contact>
      <lateral_friction value="1.1278752890747379"/>
    </contact>
    <inertial>
      <origin xyz="0.03491589100439745 0.0465545213391966 0.010952103790319353" rpy="0 -0 0"/>
      <mass value="0.0013389475099817377"/>
      <inertia ixx="0.00000010706989938733928" ixy="0" ixz="0" iyy="0.00000010706989938733928" iyz="0" izz="0.00000010706989938733928"/>
    </inertial>
    <visual>
      <origin xyz="0.03491589100439745 0.0465545213391966 0.010952103790319353" rpy="0 -0 0"/>
      <geometry><box size="0.021904207580638706 0.021904207580638706 0.021904207580638706"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.03491589100439745 0.0465545213391966 0.010952103790319353" rpy="0 -0 0"/>
      <geometry><box size="0.021904207580638706 0.021904207580638706 0.021904207580638706"/></geometry>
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
