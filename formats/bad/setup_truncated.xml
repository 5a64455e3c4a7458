<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<InverseKinematicsTool name="trial">
		<results_directory>./</results_directory>
		<model_file>good/minimal.osim</model_file>
		<constraint_weight>Inf</constraint_weight>
		<accuracy>1e-05</accuracy>
		<IKTaskSet>
			<objects>
				<IKMarkerTask name="ASIS">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="SACR">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="THIGH">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="KNEE">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IK