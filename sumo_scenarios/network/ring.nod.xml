<?xml version="1.0" encoding="UTF-8"?>
<nodes>
    <node id="n0" x="1054.930" y="577.465" type="priority"/>
    <node id="n1" x="577.465" y="1054.930" type="priority"/>
    <node id="n2" x="100.000" y="577.465" type="priority"/>
    <node id="n3" x="577.465" y="100.000" type="priority"/>
</nodes>
