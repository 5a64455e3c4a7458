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
				<IKMarkerTask name="SHANK">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="ANKLE">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKCoordinateTask name="knee_angle">
					<apply>true</apply>
					<weight>0.1</weight>
					<value_type>default_value</value_type>
				</IKCoordinateTask>
			</objects>
		</IKTaskSet>
		<marker_file>good/trial.trc</marker_file>
		<coordinate_file>Unassigned</coordinate_file>
		<time_range>5 6</time_range>
		<report_errors>true</report_errors>
		<output_motion_file>good/trial_ik.mot</output_motion_file>
		<report_marker_locations>false</report_marker_locations>
	</InverseKinematicsTool>
</OpenSimDocument>
