<application>
  <name>careful</name>
  <description>careful: reads a person's transport movement (Optotrak, iCub camera, key presses)
    and publishes, while the movement goes on, whether the object needs care and whether it is heavy,
    on /careful/prediction:o (proto/careful.thrift's Prediction). Control: yarp rpc /careful/rpc.</description>
  <version>1.0</version>
  <authors>
    <author>careful</author>
  </authors>

  <module>
    <name>careful</name>
    <parameters>serve --name /careful --models models</parameters>
    <node>localhost</node>
    <prefix></prefix>
    <dependencies>
      <port timeout="10">/root</port>
    </dependencies>
  </module>

  <!-- What the service sees: yarpview on /careful/debug/image:o (the camera image as the flow
       used it, annotated: proto/debug-image.md), and yarpscope on /careful/scope:o (its layout
       app/careful-scope.xml; yarpscope connects to the port itself). -->
  <module>
    <name>yarpview</name>
    <parameters>--name /yarpview/careful/img:i</parameters>
    <node>localhost</node>
    <prefix></prefix>
  </module>
  <module>
    <name>yarpscope</name>
    <parameters>--xml app/careful-scope.xml</parameters>
    <node>localhost</node>
    <prefix></prefix>
    <dependencies>
      <port timeout="20">/careful/scope:o</port>
    </dependencies>
  </module>

  <connection>
    <from>/optotrak/markers:o</from>
    <to>/careful/mocap:i</to>
    <protocol>tcp</protocol>
  </connection>
  <connection>
    <from>/icub/cam/left</from>
    <to>/careful/camera:i</to>
    <protocol>fast_tcp</protocol>
  </connection>
  <connection>
    <from>/keyboard/keys:o</from>
    <to>/careful/keys:i</to>
    <protocol>tcp</protocol>
  </connection>
  <connection>
    <from>/careful/debug/image:o</from>
    <to>/yarpview/careful/img:i</to>
    <protocol>udp</protocol>
  </connection>
</application>
