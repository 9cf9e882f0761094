<?xml version="1.0" encoding="UTF-8" ?>
<!-- yarpscope layout for /careful/scope:o (proto/scope.md gives the fields by index); run
     yarpscope with the option xml set to this file (app/careful.xml does).
     One row per 22 Hz feature frame while a transport goes on; -1 where there is no value yet. -->
<portscope rows="3" columns="1" carrier="tcp">
  <plot gridx="0" gridy="0" hspan="1" vspan="1" title="hand speed (mm/s)" size="30"
        minval="-1" maxval="1500" autorescale="true" bgcolor="white">
    <graph remote="/careful/scope:o" index="4" color="Red" title="hand_speed" size="2" type="lines" />
  </plot>
  <plot gridx="0" gridy="1" hspan="1" vspan="1" title="flow speed and phase" size="30"
        minval="-1" maxval="5" autorescale="true" bgcolor="white">
    <graph remote="/careful/scope:o" index="5" color="Blue" title="flow_speed" size="2" type="lines" />
    <graph remote="/careful/scope:o" index="3" color="Black" title="phase" size="2" type="lines" />
  </plot>
  <plot gridx="0" gridy="2" hspan="1" vspan="1" title="P(careful), P(heavy) per source" size="30"
        minval="-1" maxval="1" bgcolor="white">
    <graph remote="/careful/scope:o" index="6" color="Red" title="mocap_p_careful" size="2" type="lines" />
    <graph remote="/careful/scope:o" index="7" color="DarkRed" title="mocap_p_heavy" size="1" type="lines" />
    <graph remote="/careful/scope:o" index="8" color="Blue" title="flow_p_careful" size="2" type="lines" />
    <graph remote="/careful/scope:o" index="9" color="DarkBlue" title="flow_p_heavy" size="1" type="lines" />
    <graph remote="/careful/scope:o" index="10" color="Green" title="fused_p_careful" size="2" type="lines" />
    <graph remote="/careful/scope:o" index="11" color="DarkGreen" title="fused_p_heavy" size="1" type="lines" />
  </plot>
</portscope>
