<?xml version="1.0" encoding="UTF-8"?>
<!-- hand-made FCD fixture written by tests/data/make_sumo_fcd_small.py (not a SUMO run) -->
<fcd-export xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/fcd_file.xsd">
    <timestep time="0.00">
        <vehicle id="veh0" x="10.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="10.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-134.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="30.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh3" x="220.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="20.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="0.50">
        <vehicle id="veh0" x="16.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="16.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-129.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="35.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh3" x="227.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="27.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="1.00">
        <vehicle id="veh0" x="23.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="23.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-124.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="40.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh3" x="234.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="34.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="1.50">
        <vehicle id="veh0" x="29.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="29.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-119.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="45.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh3" x="241.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="41.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="2.00">
        <vehicle id="veh0" x="36.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="36.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-114.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="50.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="0.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="0.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="248.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="48.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="2.50">
        <vehicle id="veh0" x="42.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="42.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-109.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="55.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="5.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="5.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="255.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="55.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="3.00">
        <vehicle id="veh0" x="49.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="49.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-104.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="60.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="10.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="10.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="262.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="62.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="3.50">
        <vehicle id="veh0" x="55.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="55.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-99.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="65.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="15.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="15.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="269.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="69.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="4.00">
        <vehicle id="veh0" x="62.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="62.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-94.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="70.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="20.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="20.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="276.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="76.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="4.50">
        <vehicle id="veh0" x="68.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="68.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-89.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="75.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="25.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="25.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="283.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="83.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="5.00">
        <vehicle id="veh0" x="75.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="75.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-84.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="80.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="30.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="30.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="290.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="90.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="5.50">
        <vehicle id="veh0" x="81.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="81.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-79.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="85.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="35.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="35.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="297.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="97.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="6.00">
        <vehicle id="veh0" x="88.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="88.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-74.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="90.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="40.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="40.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="304.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="104.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="6.50">
        <vehicle id="veh0" x="94.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="94.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-69.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="95.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="45.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="45.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="311.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="111.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="7.00">
        <vehicle id="veh0" x="101.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="101.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-64.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="100.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="50.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="50.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="318.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="118.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="7.50">
        <vehicle id="veh0" x="107.50" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="107.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-59.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="105.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="55.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="55.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="325.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="125.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="8.00">
        <vehicle id="veh0" x="114.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="114.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-54.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="110.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="60.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="60.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="332.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="132.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="8.50">
        <vehicle id="veh0" x="120.50" y="-4.47" angle="82.60" type="DEFAULT_VEHTYPE" speed="13.11" pos="120.50" lane="E0_0" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-49.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="115.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="65.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="65.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="339.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="139.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="9.00">
        <vehicle id="veh0" x="127.00" y="-3.20" angle="77.01" type="DEFAULT_VEHTYPE" speed="13.34" pos="127.00" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-44.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="120.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="70.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="70.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="346.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="146.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="9.50">
        <vehicle id="veh0" x="133.50" y="-1.93" angle="82.60" type="DEFAULT_VEHTYPE" speed="13.11" pos="133.50" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-39.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="125.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="75.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="75.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="353.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="153.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="10.00">
        <vehicle id="veh0" x="140.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="140.00" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-34.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="130.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="80.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="80.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="360.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="160.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="10.50">
        <vehicle id="veh0" x="146.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="146.50" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-29.71" angle="0.00" type="DEFAULT_VEHTYPE" speed="8.75" pos="134.69" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="85.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="85.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="367.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="167.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="11.00">
        <vehicle id="veh0" x="153.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="153.00" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-25.65" angle="0.00" type="DEFAULT_VEHTYPE" speed="7.50" pos="138.75" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="90.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="90.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="374.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="174.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="11.50">
        <vehicle id="veh0" x="159.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="159.50" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-22.21" angle="0.00" type="DEFAULT_VEHTYPE" speed="6.25" pos="142.19" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="95.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="95.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="381.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="181.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="12.00">
        <vehicle id="veh0" x="166.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="166.00" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-19.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="5.00" pos="145.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="100.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="100.00" lane="E0_0" slope="0.00"/>
        <vehicle id="veh3" x="388.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="14.00" pos="188.00" lane="E1_0" slope="0.00"/>
    </timestep>
    <timestep time="12.50">
        <vehicle id="veh0" x="172.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="172.50" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-16.90" angle="0.00" type="DEFAULT_VEHTYPE" speed="5.00" pos="147.50" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="105.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="105.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="13.00">
        <vehicle id="veh0" x="179.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="179.00" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="204.80" y="-14.40" angle="0.00" type="DEFAULT_VEHTYPE" speed="5.00" pos="150.00" lane="S1_0" slope="0.00"/>
        <vehicle id="veh2" x="110.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="110.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="13.50">
        <vehicle id="veh0" x="185.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="185.50" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="205.12" y="-11.93" angle="14.92" type="DEFAULT_VEHTYPE" speed="5.00" pos="2.50" lane=":J1_0_0" slope="0.00"/>
        <vehicle id="veh2" x="115.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="115.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="14.00">
        <vehicle id="veh0" x="192.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="192.00" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="206.07" y="-9.62" angle="29.84" type="DEFAULT_VEHTYPE" speed="5.00" pos="5.00" lane=":J1_0_0" slope="0.00"/>
        <vehicle id="veh2" x="120.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="120.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="14.50">
        <vehicle id="veh0" x="198.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="198.50" lane="E0_1" slope="0.00"/>
        <vehicle id="veh1" x="207.58" y="-7.64" angle="44.76" type="DEFAULT_VEHTYPE" speed="5.00" pos="7.50" lane=":J1_0_0" slope="0.00"/>
        <vehicle id="veh2" x="125.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="125.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="15.00">
        <vehicle id="veh0" x="205.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="5.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="209.55" y="-6.11" angle="59.68" type="DEFAULT_VEHTYPE" speed="5.00" pos="10.00" lane=":J1_0_0" slope="0.00"/>
        <vehicle id="veh2" x="130.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="130.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="15.50">
        <vehicle id="veh0" x="211.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="11.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="211.85" y="-5.14" angle="74.60" type="DEFAULT_VEHTYPE" speed="5.00" pos="12.50" lane=":J1_0_0" slope="0.00"/>
        <vehicle id="veh2" x="135.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="135.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="16.00">
        <vehicle id="veh0" x="218.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="18.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="214.32" y="-4.80" angle="89.52" type="DEFAULT_VEHTYPE" speed="5.00" pos="15.00" lane=":J1_0_0" slope="0.00"/>
        <vehicle id="veh2" x="140.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="140.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="16.50">
        <vehicle id="veh0" x="224.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="24.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="217.05" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="5.97" pos="17.05" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="145.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="145.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="17.00">
        <vehicle id="veh0" x="231.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="31.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="220.29" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="6.97" pos="20.29" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="150.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="150.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="17.50">
        <vehicle id="veh0" x="237.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="37.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="224.02" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="7.97" pos="24.02" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="155.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="155.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="18.00">
        <vehicle id="veh0" x="244.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="44.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="228.26" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="8.97" pos="28.26" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="160.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="160.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="18.50">
        <vehicle id="veh0" x="250.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="50.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="232.99" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="9.97" pos="32.99" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="165.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="165.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="19.00">
        <vehicle id="veh0" x="257.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="57.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="238.23" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.97" pos="38.23" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="170.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="10.00" pos="170.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="19.50">
        <vehicle id="veh0" x="263.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="63.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="243.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="11.97" pos="43.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="174.69" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="8.75" pos="174.69" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="20.00">
        <vehicle id="veh0" x="270.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="70.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="249.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="49.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="178.75" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="7.50" pos="178.75" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="20.50">
        <vehicle id="veh0" x="276.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="76.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="255.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="55.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="182.19" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="6.25" pos="182.19" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="21.00">
        <vehicle id="veh0" x="283.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="83.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="261.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="61.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="185.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="5.00" pos="185.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="21.50">
        <vehicle id="veh0" x="289.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="89.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="267.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="67.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="187.19" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="3.75" pos="187.19" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="22.00">
        <vehicle id="veh0" x="296.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="96.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="273.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="73.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="188.75" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="2.50" pos="188.75" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="22.50">
        <vehicle id="veh0" x="302.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="102.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="279.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="79.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="189.69" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="1.25" pos="189.69" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="23.00">
        <vehicle id="veh0" x="309.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="109.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="285.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="85.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="23.50">
        <vehicle id="veh0" x="315.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="115.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="291.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="91.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="24.00">
        <vehicle id="veh0" x="322.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="122.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="297.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="97.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="24.50">
        <vehicle id="veh0" x="328.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="128.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="303.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="103.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="25.00">
        <vehicle id="veh0" x="335.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="135.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="309.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="109.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="25.50">
        <vehicle id="veh0" x="341.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="141.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="315.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="115.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="26.00">
        <vehicle id="veh0" x="348.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="148.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="321.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="121.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="26.50">
        <vehicle id="veh0" x="354.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="154.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="327.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="127.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="27.00">
        <vehicle id="veh0" x="361.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="161.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="333.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="133.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="0.00" pos="190.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="27.50">
        <vehicle id="veh0" x="367.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="167.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="339.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="139.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="190.25" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="1.00" pos="190.25" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="28.00">
        <vehicle id="veh0" x="374.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="174.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="345.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="145.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="191.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="2.00" pos="191.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="28.50">
        <vehicle id="veh0" x="380.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="180.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="351.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="151.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="192.25" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="3.00" pos="192.25" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="29.00">
        <vehicle id="veh0" x="387.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="187.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="357.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="157.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="194.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="4.00" pos="194.00" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="29.50">
        <vehicle id="veh0" x="393.50" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="193.50" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="363.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="163.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="196.25" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="5.00" pos="196.25" lane="E0_0" slope="0.00"/>
    </timestep>
    <timestep time="30.00">
        <vehicle id="veh0" x="400.00" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.00" pos="200.00" lane="E1_1" slope="0.00"/>
        <vehicle id="veh1" x="369.96" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="12.00" pos="169.96" lane="E1_0" slope="0.00"/>
        <vehicle id="veh2" x="199.00" y="-4.80" angle="90.00" type="DEFAULT_VEHTYPE" speed="6.00" pos="199.00" lane="E0_0" slope="0.00"/>
    </timestep>
</fcd-export>
