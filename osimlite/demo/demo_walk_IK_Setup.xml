<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<InverseKinematicsTool name="demo_walk">
		<results_directory>./</results_directory>
		<model_file>demo_manual.osim</model_file>
		<constraint_weight>Inf</constraint_weight>
		<accuracy>1e-05</accuracy>
		<IKTaskSet>
			<objects>
				<IKMarkerTask name="R.ASIS">
					<apply>true</apply>
					<weight>20</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.ASIS">
					<apply>true</apply>
					<weight>20</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.PSIS">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.PSIS">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="V.Sacral">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Thigh.Upper.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Thigh.Upper.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Thigh.Lower.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Thigh.Lower.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Knee.Lat">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Knee.Med">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Shank.Upper.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Shank.Upper.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Shank.Lower.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Shank.Lower.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Ankle.Lat">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Ankle.Med">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Heel">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Toe">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="R.Foot.Lat">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Thigh.Upper.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Thigh.Upper.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Thigh.Lower.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Thigh.Lower.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Knee.Lat">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Knee.Med">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Shank.Upper.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Shank.Upper.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Shank.Lower.Ant">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Shank.Lower.Post">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Ankle.Lat">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Ankle.Med">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Heel">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Toe">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
				<IKMarkerTask name="L.Foot.Lat">
					<apply>true</apply>
					<weight>1</weight>
				</IKMarkerTask>
			</objects>
		</IKTaskSet>
		<marker_file>demo_walk.trc</marker_file>
		<coordinate_file>Unassigned</coordinate_file>
		<time_range>0 1.2</time_range>
		<report_errors>true</report_errors>
		<output_motion_file>demo_walk_ik.mot</output_motion_file>
		<report_marker_locations>false</report_marker_locations>
	</InverseKinematicsTool>
</OpenSimDocument>
